"""Tet meshes the project generates itself: boxes (the paper's 30×5×5 bar, cubes) and cages.

A box of nx×ny×nz unit cells is split into 6 tets per cell along the main diagonal (Kuhn
subdivision), which gives a conforming, positively oriented mesh.
"""

from __future__ import annotations

import numpy as np

# the six monotone paths 000 -> 111 through the cube's corners (bit order x, y, z)
_KUHN = np.array([[0, 4, 6, 7], [0, 4, 5, 7], [0, 2, 6, 7], [0, 2, 3, 7], [0, 1, 5, 7], [0, 1, 3, 7]])


def box(nx: int, ny: int, nz: int, size=(1.0, 1.0, 1.0), origin=(0.0, 0.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Box of ``nx×ny×nz`` cells spanning ``size`` from ``origin``: ``V (n, 3)``, ``T (6·cells, 4)``."""
    if min(nx, ny, nz) < 1:
        raise ValueError(f"a box needs at least one cell per axis, got {nx}x{ny}x{nz}")
    xs = np.linspace(0, size[0], nx + 1) + origin[0]
    ys = np.linspace(0, size[1], ny + 1) + origin[1]
    zs = np.linspace(0, size[2], nz + 1) + origin[2]
    X, Y, Z = np.meshgrid(xs, ys, zs, indexing="ij")
    V = np.c_[X.ravel(), Y.ravel(), Z.ravel()]

    def vid(i, j, k):
        return (i * (ny + 1) + j) * (nz + 1) + k

    i, j, k = np.meshgrid(np.arange(nx), np.arange(ny), np.arange(nz), indexing="ij")
    i, j, k = i.ravel(), j.ravel(), k.ravel()
    corners = np.stack([vid(i + (c >> 2 & 1), j + (c >> 1 & 1), k + (c & 1)) for c in range(8)], axis=1)
    T = corners[:, _KUHN].reshape(-1, 4)
    return V, _orient(V, T)


def _orient(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    P = V[T]
    det = np.linalg.det(np.transpose(P[:, 1:] - P[:, :1], (0, 2, 1)))
    T = T.copy()
    T[det < 0] = T[det < 0][:, [1, 0, 2, 3]]
    return T


def bar(nx: int = 30, ny: int = 5, nz: int = 5) -> tuple[np.ndarray, np.ndarray]:
    """The paper's bar (Figure 2): unit cells, ``nx × ny × nz`` long."""
    return box(nx, ny, nz, size=(float(nx), float(ny), float(nz)))


def cube(n: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """The unit cube with n cells per side (Figure 1)."""
    return box(n, n, n)


def cage_of_size(target_tets: int, aspect=(4.0, 1.0, 1.0)) -> tuple[np.ndarray, np.ndarray]:
    """A box cage with about ``target_tets`` tets and the given aspect ratio (benchmarks)."""
    a = np.asarray(aspect, dtype=float)
    c = (target_tets / 6.0 / a.prod()) ** (1.0 / 3.0)
    n = np.maximum(1, np.round(a * c).astype(int))
    return box(int(n[0]), int(n[1]), int(n[2]), size=tuple(n.astype(float)))
