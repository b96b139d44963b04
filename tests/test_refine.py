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
