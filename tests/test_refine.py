"""Red refinement of tet meshes and the exact transfer of a piecewise-affine map."""

import numpy as np

from bsi_icp import metrics
from bsi_icp.mesh.generate import box
from bsi_icp.mesh.refine import subdivide, transfer


def _jacobians(V, T, U):
    D0 = np.transpose(V[T[:, 1:]] - V[T[:, :1]], (0, 2, 1))
    D1 = np.transpose(U[T[:, 1:]] - U[T[:, :1]], (0, 2, 1))
    return D1 @ np.linalg.inv(D0)


def test_subdivide_is_conforming_oriented_and_keeps_volume():
    V, T = box(3, 2, 2)
    V2, T2, P = subdivide(V, T)
    assert T2.shape == (8 * len(T), 4)
    vol = np.linalg.det(V2[T2[:, 1:]] - V2[T2[:, :1]]) / 6
    assert vol.min() > 0
    assert np.isclose(vol.sum(), np.prod(np.ptp(V, axis=0)))
    # conforming: every interior face is shared by exactly two tets, boundary faces by one
    F = np.sort(T2[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    _, cnt = np.unique(F, axis=0, return_counts=True)
    assert set(cnt.tolist()) == {1, 2}
    # boundary area of the refined mesh = the box's surface area
    Fb = np.unique(F, axis=0, return_counts=True)
    tri = Fb[0][Fb[1] == 1]
    area = 0.5 * np.linalg.norm(np.cross(V2[tri[:, 1]] - V2[tri[:, 0]], V2[tri[:, 2]] - V2[tri[:, 0]]), axis=1).sum()
    a, b, c = np.ptp(V, axis=0)
    assert np.isclose(area, 2 * (a * b + b * c + a * c))


def test_transfer_carries_a_piecewise_affine_map_exactly():
    rng = np.random.default_rng(1)
    V, T = box(2, 2, 2)
    U = V + 0.08 * rng.standard_normal(V.shape)   # a piecewise-affine map on the coarse tets
    V2, T2, P = subdivide(V, T)
    U2 = transfer(P, U)
    parent = np.repeat(np.arange(len(T)), 8)
    A, A2 = _jacobians(V, T, U), _jacobians(V2, T2, U2)
    assert np.allclose(A2, A[parent], atol=1e-12)
    d, d2 = metrics.tet_distortion(A), metrics.tet_distortion(A2)
    assert np.isclose(d2["isometric"].max(), d["isometric"].max())
    assert int(d2["flipped"].sum()) == int(d["flipped"].sum())


def _two_close_blocks(gap: float):
    """Two unit cubes' surfaces side by side in x, ``gap`` apart (one watertight surface of two parts)."""
    import trimesh

    a = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    a = a.subdivide().subdivide()
    b = a.copy()
    b.apply_translation((1.0 + gap, 0.0, 0.0))
    m = trimesh.util.concatenate([a, b])
    return np.asarray(m.vertices, float), np.asarray(m.faces, np.int64)


def _faces_components(T):
    """Connected components of tets through shared faces."""
    import scipy.sparse as sps
    from scipy.sparse.csgraph import connected_components

    F = np.sort(T[:, [[1, 2, 3], [0, 2, 3], [0, 1, 3], [0, 1, 2]]].reshape(-1, 3), axis=1)
    _, inv = np.unique(F, axis=0, return_inverse=True)
    owner = np.repeat(np.arange(len(T)), 4)
    G = sps.csr_matrix((np.ones(len(owner)), (owner, inv.ravel())))
    return connected_components(G @ G.T, directed=False)[0]


def test_grid_cage_parents_contain_each_fine_tet_and_carry_the_map_exactly():
    from bsi_icp.mesh.embedding import locate
    from bsi_icp.mesh.solid_cage import solid_cells

    SV, SF = _two_close_blocks(gap=0.3)
    cells = solid_cells(SV, SF, target_tets=3000)    # cells of about 0.2: the blocks apart
    FV, FT = cells.tets()
    CV, CT = cells.parents().tets()                  # cells of about 0.4: the blocks share cells
    assert _faces_components(FT) == 2 and _faces_components(CT) == 1
    assert len(CT) < len(FT) / 4
    # every fine tet lies in one coarse tet: its centroid's coarse tet holds its four corners
    tc, _ = locate(CV, CT, FV[FT].mean(axis=1), tol=-1e-9)
    assert (tc >= 0).all()
    X = CV[CT[tc]]                                    # (m, 4, 3) the coarse tet of each fine tet
    D = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    lam = np.linalg.solve(D[:, None], (FV[FT] - X[:, :1])[..., None])[..., 0]   # (m, 4, 3)
    bary = np.concatenate([1 - lam.sum(axis=2, keepdims=True), lam], axis=2)
    assert bary.min() >= -1e-9
    # so a map affine on each coarse tet has the coarse Jacobian on each fine tet
    rng = np.random.default_rng(0)
    U = CV + 0.03 * rng.standard_normal(CV.shape)
    tv, bv = locate(CV, CT, FV, tol=1e-9)
    UF = np.einsum("ij,ijk->ik", bv, U[CT[tv]])
    np.testing.assert_allclose(_jacobians(FV, FT, UF), _jacobians(CV, CT, U)[tc], atol=1e-9)
    # and every surface vertex is in the fine cage
    assert (locate(FV, FT, SV)[0] >= 0).all()


def test_a_refined_cage_starts_with_its_parents_working_set():
    from bsi_icp.registration import icp
    from bsi_icp.registration.icp import refined_warm
    from bsi_icp.sv.step import WarmStart, WorkingSet

    tight = np.array([[True, False, False], [False, False, True]])
    band = np.array([[True, True, False], [False, False, True]])
    parent = np.array([2, 0, 0, 1])
    w = refined_warm(WarmStart(x=np.zeros(5), working=WorkingSet(m=3, tight=tight, band=band)), parent)
    assert w.working.m == 4 and w.x is None            # x: the refined cage's own start, set by the step
    assert w.start_shift == icp.REFINED_START_SHIFT
    np.testing.assert_array_equal(w.working.tight, tight[:, parent])
    np.testing.assert_array_equal(w.working.band, [[False, True, True, True], [True, False, False, False]])
    assert refined_warm(WarmStart(), parent) is None and refined_warm(None, parent) is None
