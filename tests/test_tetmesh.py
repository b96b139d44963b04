import numpy as np
import pytest

from bsi_icp.errors import MeshError
from bsi_icp.mesh.generate import bar, box
from bsi_icp.mesh.tetmesh import TetMesh


def test_jacobian_operator_matches_per_tet_solve():
    V, T = box(3, 2, 2)
    mesh = TetMesh(V, T)
    rng = np.random.default_rng(0)
    U = V @ rng.normal(size=(3, 3)) + rng.normal(size=(len(V), 3)) * 0.1
    A_op = (mesh.B @ U.ravel()).reshape(-1, 3, 3)
    # independent reference: solve A [v1-v0 v2-v0 v3-v0] = [u1-u0 ...] tet by tet
    for j in range(0, mesh.m, 7):
        t = mesh.T[j]
        D = (V[t[1:]] - V[t[0]]).T
        E = (U[t[1:]] - U[t[0]]).T
        np.testing.assert_allclose(A_op[j], E @ np.linalg.inv(D), atol=1e-12)
    np.testing.assert_allclose(A_op, mesh.jacobians(U), atol=1e-12)


def test_affine_map_has_constant_jacobian_and_volumes_normalized():
    V, T = bar(6, 2, 2)
    mesh = TetMesh(V, T)
    M = np.array([[1.0, 0.2, 0], [0, 0.9, 0.1], [0.3, 0, 1.1]])
    A = mesh.jacobians(V @ M.T + 5.0)
    np.testing.assert_allclose(A, np.broadcast_to(M, A.shape), atol=1e-12)
    assert mesh.volumes.sum() == pytest.approx(1.0)
    assert (mesh.volumes > 0).all()


def test_face_adjacency_counts_interior_faces():
    V, T = box(2, 2, 2)
    mesh = TetMesh(V, T)
    pairs = mesh.face_adjacency
    n_faces_total = 4 * mesh.m
    n_boundary = len(mesh.boundary_faces)
    assert 2 * len(pairs) + n_boundary == n_faces_total
    assert n_boundary == 6 * (2 * 2) * 2  # 6 sides of 2x2 squares, 2 triangles each
    assert (pairs[:, 0] < pairs[:, 1]).all()


def test_negative_tets_are_reoriented():
    V, T = box(1, 1, 1)
    T2 = T.copy()
    T2[0] = T2[0][[1, 0, 2, 3]]
    mesh = TetMesh(V, T2)
    assert (np.linalg.det(mesh.jacobians(V)) > 0).all()


def test_degenerate_tet_is_rejected_with_its_index():
    V, T = box(1, 1, 1)
    V = np.vstack([V, [0.5, 0.5, 0.0]])
    T = np.vstack([T, [0, 1, 2, len(V) - 1]])  # coplanar with the face z = 0
    V[2] = [0.0, 1.0, 0.0]
    with pytest.raises(MeshError, match="degenerate"):
        TetMesh(V, np.vstack([T, [0, 2, 4, 6]]))  # x = 0 face corners: coplanar


def test_bad_indices_and_nan_are_rejected():
    V, T = box(1, 1, 1)
    with pytest.raises(MeshError, match="outside"):
        TetMesh(V, np.vstack([T, [0, 1, 2, 99]]))
    V2 = V.copy()
    V2[3, 1] = np.nan
    with pytest.raises(MeshError, match="NaN"):
        TetMesh(V2, T)


@pytest.mark.parametrize("offset", [0, 2 ** 21])   # packed keys, and the lexicographic sort past 2²¹
def test_boundary_faces_are_the_faces_of_one_tet(offset):
    from bsi_icp.mesh.tetmesh import boundary_face_owners

    V, T = box(4, 3, 2)
    T = np.random.default_rng(0).permutation(T) + offset
    F, owner = boundary_face_owners(T)
    faces = T[:, [[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]]].reshape(-1, 3)
    _, inv, counts = np.unique(np.sort(faces, axis=1), axis=0, return_inverse=True, return_counts=True)
    once = counts[inv.ravel()] == 1
    np.testing.assert_array_equal(F, faces[once])
    np.testing.assert_array_equal(owner, np.repeat(np.arange(len(T)), 4)[once])
    assert len(F) == 2 * (4 * 3 + 3 * 2 + 4 * 2) * 2
