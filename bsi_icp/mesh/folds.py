"""Surface folds: triangles whose normal opposes their edge-neighbours' normals.

With unit normals n_t of the triangles of a surface (V, F) and E(t) the triangles sharing an
edge with t, triangle t is *folded* on V when

    n_t · Σ_{u ∈ E(t)} n_u ≤ 0,

and a deformation V₀ → V₁ of the same connectivity *folds* t when t is folded on V₁ and was
not on V₀. The test compares each triangle with its own neighbours only, so a rigid motion or
a rotated patch folds nothing (unlike a normal compared with its rest normal,
:func:`bsi_icp.metrics.triangle_flips`, which counts every triangle turned by more than 90°).
A degenerate triangle (zero area) counts as folded.
"""

from __future__ import annotations

import numpy as np

from ..metrics import triangle_cross


def edge_neighbours(F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(a, b)`` of triangles sharing an edge, each pair once, ``(p,)`` and ``(p,)``;
    an edge shared by more than two triangles gives every pair of them."""
    F = np.asarray(F, dtype=np.int64)
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    tri = np.tile(np.arange(len(F)), 3)
    order = np.lexsort((E[:, 1], E[:, 0]))
    E, tri = E[order], tri[order]
    same = np.all(E[1:] == E[:-1], axis=1)
    a, b = tri[:-1][same], tri[1:][same]
    # three or more triangles on one edge: also pair the first with the third, ...
    two = same[:-1] & same[1:]
    if two.any():
        a = np.concatenate([a, tri[:-2][two]])
        b = np.concatenate([b, tri[2:][two]])
    return a, b


def _unit(N: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(N, axis=1, keepdims=True)
    return np.where(n > 0, N / np.where(n > 0, n, 1.0), 0.0)


def unit_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit normals ``(f, 3)`` (zero for a degenerate triangle)."""
    return _unit(triangle_cross(V, F))


def _folded_normals(n: np.ndarray, pairs: tuple[np.ndarray, np.ndarray]) -> np.ndarray:
    """Mask of the triangles folded among their edge-neighbours ``pairs``, given their unit
    normals ``n (f, 3)``."""
    a, b = pairs
    idx = np.concatenate([a, b])
    nb = np.concatenate([n[b], n[a]])
    S = np.stack([np.bincount(idx, nb[:, j], minlength=len(n)) for j in range(3)], axis=1)
    return np.einsum("ij,ij->i", n, S) <= 0


def folded(V: np.ndarray, F: np.ndarray, pairs: tuple[np.ndarray, np.ndarray] | None = None) -> np.ndarray:
    """Mask ``(f,)`` of the triangles folded on V (module docstring)."""
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    return _folded_normals(unit_normals(V, F), edge_neighbours(F) if pairs is None else pairs)


class FoldCounter:
    """``count(V1)``: the folds of ``V0 → V1`` (:func:`surface_folds`) for many V1 of one
    surface ``V0 (n, 3)``, ``F (f, 3)``: the edge pairs and the rest folds are found once."""

    def __init__(self, V0: np.ndarray, F: np.ndarray):
        self.F = np.asarray(F, dtype=np.int64)
        self.pairs = edge_neighbours(self.F)
        self.rest_cross = triangle_cross(np.asarray(V0, dtype=float), self.F)
        self.rest = _folded_normals(_unit(self.rest_cross), self.pairs)

    def new_folds(self, V1: np.ndarray) -> np.ndarray:
        """Mask ``(f,)`` of the triangles folded on V1 and not on V0."""
        return folded(V1, self.F, self.pairs) & ~self.rest

    def count(self, V1: np.ndarray) -> int:
        return int(self.new_folds(V1).sum())

    def measure(self, V1: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(new folds (f,), normal reversals (f,))`` of V0 → V1 from one cross product per
        triangle: :meth:`new_folds`, and n0 · n1 ≤ 0 as :func:`bsi_icp.metrics.triangle_flips`."""
        N = triangle_cross(np.asarray(V1, dtype=float), self.F)
        return _folded_normals(_unit(N), self.pairs) & ~self.rest, np.sum(self.rest_cross * N, axis=1) <= 0


def new_folds(V0: np.ndarray, V1: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Mask ``(f,)`` of the triangles folded on V1 and not on V0."""
    pairs = edge_neighbours(F)
    return folded(V1, F, pairs) & ~folded(V0, F, pairs)


def surface_folds(V0: np.ndarray, V1: np.ndarray, F: np.ndarray) -> int:
    """Number of triangles the deformation V0 → V1 folds."""
    return int(new_folds(V0, V1, F).sum())
