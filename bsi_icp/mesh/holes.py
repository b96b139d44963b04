"""Small holes of an almost closed surface: found, and closed for an inside/outside test.

A scan or a repaired mesh often has a few tiny holes (a face removed at a non-manifold edge, a
pinhole of the reconstruction). Ray-cast occupancy needs a closed surface, so the solid cage
closes each hole with a fan of triangles about its centroid, on a copy used only for the
occupancy; the cage still keeps every cell holding a vertex of the surface or crossed by one of
its edges (mesh.solid_cage). A hole is a connected set of boundary edges; a surface is *almost
closed* when every hole has at most ``max_edges`` of them, and a larger opening (an open crown,
a cut scan) is a real boundary.
"""

from __future__ import annotations

import numpy as np


def boundary_holes(F: np.ndarray) -> list[np.ndarray]:
    """The holes of ``F (f, 3)``: its boundary half-edges ``(e, 2)`` (each edge used by one face,
    tail to head in that face's orientation), grouped by the boundary vertices they connect (a
    pinched boundary, two loops through one vertex, is one hole)."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    F = np.asarray(F, dtype=np.int64)
    H = np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]])
    _, inv, cnt = np.unique(np.sort(H, axis=1), axis=0, return_inverse=True, return_counts=True)
    B = H[cnt[inv.ravel()] == 1]
    if len(B) == 0:
        return []
    n = int(F.max()) + 1
    _, label = connected_components(sp.coo_matrix((np.ones(len(B)), (B[:, 0], B[:, 1])), shape=(n, n)),
                                    directed=False)
    lab = label[B[:, 0]]
    return [B[lab == k] for k in np.unique(lab)]


def almost_closed(F: np.ndarray, max_edges: int = 16) -> bool:
    """True when ``F`` is closed or each of its holes has at most ``max_edges`` boundary edges."""
    return all(len(h) <= max_edges for h in boundary_holes(F))


def close_small_holes(V: np.ndarray, F: np.ndarray, max_edges: int = 16) -> tuple[np.ndarray, np.ndarray] | None:
    """``(V', F')``: V with one centroid per hole appended and F with a fan over each hole's
    boundary edges (each edge taken against its face's orientation, so the fan is oriented like
    the surface); the surface itself when closed; None when a hole has more than ``max_edges``
    boundary edges."""
    H = boundary_holes(F)
    if any(len(h) > max_edges for h in H):
        return None
    V, F = np.asarray(V, float), np.asarray(F, np.int64)
    if not H:
        return V, F
    centres = np.stack([V[np.unique(h)].mean(axis=0) for h in H])
    fans = [np.c_[h[:, 1], h[:, 0], np.full(len(h), len(V) + i)] for i, h in enumerate(H)]
    return np.vstack([V, centres]), np.vstack([F, *fans])
