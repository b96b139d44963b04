"""mesh.cage and mesh.embedding: cage size, orientation, containment, W reproduces positions
and affine maps, bad inputs."""

import numpy as np
import open3d as o3d
import pytest

from bsi_icp.errors import MeshError
from bsi_icp.mesh.cage import enclosing_cage, interior_cage
from bsi_icp.mesh.embedding import barycentric_embedding, embed, embedding_is_contained, locate, mls_embedding
from bsi_icp.mesh.generate import box
from bsi_icp.mesh.tetmesh import TetMesh, signed_volumes


def sphere(res=12):
    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=res)
    return np.asarray(m.vertices) * [1.5, 1.0, 0.7], np.asarray(m.triangles).astype(np.int64)


def cap(res=12):
    """An open surface: the upper half of the sphere."""
    V, F = sphere(res)
    keep = np.all(V[F][:, :, 2] >= -1e-9, axis=1)
    used, F = np.unique(F[keep], return_inverse=True)
    return V[used], F.reshape(-1, 3)


@pytest.mark.parametrize("target", [500, 3000])
@pytest.mark.parametrize("shape", [sphere, cap])
def test_enclosing_cage_size_orientation_containment(shape, target):
    V, F = shape()
    CV, CT = enclosing_cage(V, F, target_tets=target, margin=0.05)
    assert abs(len(CT) - target) <= 0.3 * target
    assert signed_volumes(CV, CT).min() > 0
    TetMesh(CV, CT)
    tet, bary = locate(CV, CT, V)
    assert np.all(tet >= 0)
    W = barycentric_embedding(CV, CT, V)
    np.testing.assert_allclose(W @ CV, V, atol=1e-12)
    # the margin: points pushed 4% of the diagonal off the surface are still inside
    diag = np.linalg.norm(np.ptp(V, axis=0))
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    C = V[F].mean(1) + 0.04 * diag * N / np.linalg.norm(N, axis=1, keepdims=True)
    assert embedding_is_contained(CV, CT, C).all()


def test_enclosing_cage_is_deterministic():
    V, F = cap()
    a, b = enclosing_cage(V, F, 800), enclosing_cage(V, F, 800)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize("bad, msg", [
    (lambda V, F: (V[:0], F), "vertices of shape"),
    (lambda V, F: (V, F[:0]), "triangle surface"),
    (lambda V, F: (np.where(np.arange(len(V))[:, None] == 3, np.nan, V), F), "NaN"),
    (lambda V, F: (V, np.vstack([F, [[0, 1, len(V)]]])), "indexing past"),
])
def test_cage_bad_inputs(bad, msg):
    V, F = sphere(6)
    with pytest.raises(MeshError, match=msg):
        enclosing_cage(*bad(V, F), target_tets=200)


def test_cage_bad_parameters():
    V, F = sphere(6)
    with pytest.raises(MeshError, match="margin"):
        enclosing_cage(V, F, 500, margin=0.0)
    with pytest.raises(MeshError, match="target_tets"):
        enclosing_cage(V, F, 2)
    with pytest.raises(MeshError, match="method"):
        enclosing_cage(V, F, 500, method="nope")


def test_interior_cage_rejects_open_surface():
    V, F = cap()
    with pytest.raises(MeshError, match="open .* boundary edges.*enclosing"):
        interior_cage(V, F, 500)


def test_interior_voxel_cage_and_mls():
    V, F = sphere(16)
    CV, CT = interior_cage(V, F, 1500, method="voxel")
    assert abs(len(CT) - 1500) <= 0.3 * 1500
    TetMesh(CV, CT)
    W = embed(CV, CT, V)
    assert not embedding_is_contained(CV, CT, V).any()  # the cage lies inside S
    np.testing.assert_allclose(W @ CV, V, atol=1e-10)


@pytest.mark.slow
def test_interior_tetwild_cage():
    V, F = sphere(16)
    CV, CT = interior_cage(V, F, 1500, method="tetwild")
    TetMesh(CV, CT)
    assert 0.5 * 1500 <= len(CT) <= 2 * 1500
    W = embed(CV, CT, V)
    np.testing.assert_allclose(W @ CV, V, atol=1e-10)


def test_embeddings_reproduce_affine_maps():
    CV, CT = box(3, 3, 3, size=(1.0, 1.0, 1.0))
    rng = np.random.default_rng(0)
    inside = rng.random((200, 3))
    outside = rng.random((100, 3)) * 1.6 - 0.3
    outside = outside[~embedding_is_contained(CV, CT, outside)]
    assert len(outside) > 20
    A = rng.normal(size=(3, 3))
    t = rng.normal(size=3)
    U = CV @ A.T + t
    Wb = barycentric_embedding(CV, CT, inside)
    np.testing.assert_allclose(Wb @ U, inside @ A.T + t, atol=1e-12)
    Wm = mls_embedding(CV, CT, outside, k=16)
    np.testing.assert_allclose(Wm @ U, outside @ A.T + t, atol=1e-9)
    np.testing.assert_allclose(np.asarray(Wm.sum(axis=1)).ravel(), 1.0, atol=1e-12)
    P = np.vstack([inside, outside])
    W = embed(CV, CT, P)
    np.testing.assert_allclose(W @ U, P @ A.T + t, atol=1e-9)
    # barycentric rows are the simplicial map: 4 nonnegative entries
    assert (Wb.getnnz(axis=1) <= 4).all() and Wb.data.min() >= -1e-12
    # MLS of a point inside also reproduces it, but is not the barycentric row (it is smooth)
    with pytest.raises(MeshError, match="outside the cage"):
        barycentric_embedding(CV, CT, outside)


def test_locate_matches_brute_force():
    CV, CT = box(4, 3, 2, size=(2.0, 1.5, 1.0))
    rng = np.random.default_rng(5)
    P = rng.random((300, 3)) * [2.0, 1.5, 1.0]
    tet, bary = locate(CV, CT, P)
    X = CV[CT]
    for i in range(0, 300, 37):
        D = (X[:, 1:] - X[:, :1]).transpose(0, 2, 1)
        lam = np.linalg.solve(D, (P[i] - X[:, 0])[:, :, None])[..., 0]
        lam = np.c_[1 - lam.sum(1), lam]
        assert lam[tet[i]].min() >= -1e-10
        np.testing.assert_allclose(bary[i], lam[tet[i]], atol=1e-12)


def test_locate_on_a_non_convex_cage_finds_points_near_the_boundary_and_skips_far_ones():
    """An L-shaped cage: points inside it and on a boundary face are found; points in the
    notch (inside the bounding box, outside the cage) and far away are not, and no point is
    classified differently from the exhaustive search over every tet."""
    CV, CT = box(4, 4, 1, size=(2.0, 2.0, 0.5))
    cen = CV[CT].mean(axis=1)
    CT = CT[~((cen[:, 0] > 1.0) & (cen[:, 1] > 1.0))]        # remove a quadrant: an L
    used, inv = np.unique(CT, return_inverse=True)
    CV, CT = CV[used], inv.reshape(-1, 4)
    rng = np.random.default_rng(3)
    inside = np.c_[rng.random(100) * 2.0, rng.random(100) * 1.0, rng.random(100) * 0.5]
    on_face = np.c_[rng.random(20) * 2.0, np.zeros(20), rng.random(20) * 0.5]   # y = 0 face
    notch = np.c_[1.2 + rng.random(30) * 0.7, 1.2 + rng.random(30) * 0.7, rng.random(30) * 0.5]
    far = rng.random((30, 3)) * 3 + 5.0
    P = np.vstack([inside, on_face, notch, far])
    tet, bary = locate(CV, CT, P)
    assert (tet[:120] >= 0).all() and bary[:120].min() >= -1e-10
    assert (tet[120:] < 0).all()
    # the result matches the exhaustive search (every tet tested) on every point
    X = CV[CT]
    D = (X[:, 1:] - X[:, :1]).transpose(0, 2, 1)
    for i in range(len(P)):
        lam = np.linalg.solve(D, (P[i] - X[:, 0])[:, :, None])[..., 0]
        lam = np.c_[1 - lam.sum(1), lam]
        assert (lam.min(axis=1).max() >= -1e-10) == (tet[i] >= 0)
