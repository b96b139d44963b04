"""Regular refinement of a tet mesh (each tet into 8) and the exact transfer of a map to it.

``subdivide(V, T)``: every edge gets its midpoint; each tet (a, b, c, d) becomes its four
corner tets and the four tets of its inner octahedron, split along the diagonal from mid(a, c)
to mid(b, d) (red refinement). Each face of a parent is cut into the same four triangles from
both sides, so the refined mesh is conforming; children are oriented positively.

A map Φ that is affine on each parent tet is affine on each child, with the parent's
Jacobian: the refined mesh carries it exactly by moving the new vertices to the images of the
midpoints, ``U_mid = (U_a + U_b) / 2`` (``transfer``). A bound on the parent Jacobians (no
flips, distortion ≤ k) therefore holds on the refined mesh as it is.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

# the six edges of a tet (local corner pairs) and the eight children, in local ids 0..3 for
# the corners and 4 + edge number for the midpoints
_EDGES = np.array([[0, 1], [0, 2], [0, 3], [1, 2], [1, 3], [2, 3]])
_CHILDREN = np.array([
    [0, 4, 5, 6], [4, 1, 7, 8], [5, 7, 2, 9], [6, 8, 9, 3],          # corners
    [4, 5, 6, 8], [4, 5, 7, 8], [5, 6, 8, 9], [5, 7, 8, 9],          # octahedron about diagonal 5-8
])


def subdivide(V: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray, sp.csr_matrix]:
    """Refine each tet into 8: ``(V2 (n + e, 3), T2 (8 m, 4), P (n + e, n))`` with ``V2 = P V``
    (P keeps the old vertices and averages the two ends of each edge), e the edge count."""
    V = np.asarray(V, float)
    T = np.asarray(T, np.int64)
    n = len(V)
    E = np.sort(T[:, _EDGES].reshape(-1, 2), axis=1)                 # (6 m, 2)
    edges, inv = np.unique(E, axis=0, return_inverse=True)
    mid = n + inv.reshape(-1, 6)                                      # (m, 6) ids of the midpoints
    local = np.concatenate([T, mid], axis=1)                          # (m, 10)
    T2 = local[:, _CHILDREN].reshape(-1, 4)
    e = len(edges)
    rows = np.concatenate([np.arange(n), np.repeat(n + np.arange(e), 2)])
    cols = np.concatenate([np.arange(n), edges.ravel()])
    vals = np.concatenate([np.ones(n), np.full(2 * e, 0.5)])
    P = sp.csr_matrix((vals, (rows, cols)), shape=(n + e, n))
    V2 = P @ V
    D = V2[T2[:, 1:]] - V2[T2[:, :1]]
    neg = np.linalg.det(D) < 0
    T2[neg] = T2[neg][:, [1, 0, 2, 3]]
    return V2, T2, P


def transfer(P: sp.spmatrix, U: np.ndarray) -> np.ndarray:
    """The refined mesh's positions ``(n + e, 3)`` under the map with coarse positions ``U (n, 3)``."""
    return np.asarray(P @ np.asarray(U, float))


def refined_embedding(W: sp.spmatrix, FV: np.ndarray, FT: np.ndarray, P: np.ndarray,
                      tol: float = 1e-10) -> sp.csr_matrix:
    """The surface points ``P (n_S, 3)`` (at rest) as functions of the refined cage
    ``FV (n_f, 3)``, ``FT``, from their coarse embedding ``W (n_S, n_c)``: barycentric in the
    refined cage for the points it contains, the coarse row (over the coarse vertices, which
    keep their ids) for the others. At the switch the surface is then the same point for point:
    ``W_f (P U) = W U`` for any coarse positions U (exactly for the contained points, whose
    coarse map is affine on each child; by construction for the others)."""
    from .embedding import locate

    W = sp.csr_matrix(W)
    n_f = len(FV)
    tet, bary = locate(FV, FT, P, tol)
    inside = tet >= 0
    rows = np.repeat(np.flatnonzero(inside), 4)
    Wf = sp.csr_matrix((bary[inside].ravel(), (rows, np.asarray(FT)[tet[inside]].ravel())), shape=(len(P), n_f))
    if (~inside).any():
        keep = sp.diags((~inside).astype(float)) @ W
        keep = sp.csr_matrix((keep.data, keep.indices, keep.indptr), shape=(len(P), n_f))
        Wf = Wf + keep
    return Wf.tocsr()
