"""Surface metrics: the flip count of a folded sheet, by itself and inside triangle_distortion."""

import numpy as np

from bsi_icp import metrics


def _sheet(n: int = 8):
    """An n×n grid of the unit square in the plane z = 0, two triangles per cell."""
    u = np.linspace(0.0, 1.0, n + 1)
    X, Y = np.meshgrid(u, u, indexing="ij")
    V = np.c_[X.ravel(), Y.ravel(), np.zeros(X.size)]
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    F = np.r_[np.c_[a, b, c], np.c_[a, c, d]]
    return V, F


def test_a_folded_sheet_has_the_folded_triangles_flipped():
    V, F = _sheet()
    # fold the half x > 0.5 over onto x < 0.5 (mirror in the plane x = 0.5) and lift it a little:
    # exactly the triangles with their centroid beyond the fold reverse their normal
    V1 = V.copy()
    far = V[:, 0] > 0.5
    V1[far, 0] = 1.0 - V[far, 0]
    V1[far, 2] = 0.1 * (V[far, 0] - 0.5)
    beyond = V[F].mean(axis=1)[:, 0] > 0.5
    flips = metrics.triangle_flips(V, V1, F)
    assert flips.dtype == bool and flips.shape == (len(F),)
    assert np.array_equal(flips, beyond) and 0 < flips.sum() < len(F)
    tri = metrics.triangle_distortion(V, V1, F)
    assert np.array_equal(tri["flipped"].astype(bool), flips)
    assert np.all(np.isinf(tri["isometric"][flips])) and np.all(np.isfinite(tri["isometric"][~flips]))
    # a rigid motion flips nothing
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    assert not metrics.triangle_flips(V, V @ R.T + 3.0, F).any()
