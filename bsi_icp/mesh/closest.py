"""Closest points on a triangle mesh (or a point cloud), as barycentric coordinates.

``SurfaceIndex(V, F)`` is built once per surface (an open3d ``RaycastingScene`` for a mesh,
a ``cKDTree`` for a point cloud) and answers ``query(P)``: for each query point its closest
point on the surface ``c = Σ_k β_k V[corners_k]``, the triangle id, the barycentrics
``β (n, 3)`` (β ≥ 0, Σβ = 1) and the distance. Because c is a fixed combination of three
vertices, a closest point on a surface that moves with its vertices stays linear in them.

open3d works in float32; we query in coordinates centred on the surface's bounding box and
then recompute the exact closest point on the returned triangle in float64 (Ericson,
"Real-Time Collision Detection", 5.1.5), so the points lie exactly on the triangle.
For a point cloud the closest point is the nearest sample: ``corners = (i, i, i)``,
``β = (1, 0, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from scipy.spatial import cKDTree


@dataclass
class Closest:
    """Closest points: ``points (n, 3)``, ``dist (n,)``, ``face (n,)`` (−1 for a point cloud),
    ``corners (n, 3)`` vertex ids, ``bary (n, 3)`` with points = Σ_k bary[:, k] V[corners[:, k]]."""

    points: np.ndarray
    dist: np.ndarray
    face: np.ndarray
    corners: np.ndarray
    bary: np.ndarray

    def interpolate(self, values: np.ndarray) -> np.ndarray:
        """Per-vertex ``values (n_V, ...)`` interpolated at the closest points: ``(n, ...)``."""
        b = self.bary.reshape(self.bary.shape + (1,) * (values.ndim - 1))
        return (b[:, 0] * values[self.corners[:, 0]] + b[:, 1] * values[self.corners[:, 1]]
                + b[:, 2] * values[self.corners[:, 2]])


def closest_on_triangles(P: np.ndarray, A: np.ndarray, B: np.ndarray, C: np.ndarray):
    """Exact closest points of ``P (n, 3)`` on triangles ``(A, B, C)`` (each ``(n, 3)``):
    returns ``points (n, 3)`` and barycentrics ``(n, 3)`` of (A, B, C). Degenerate triangles
    fall back to their closest edge."""
    P, A, B, C = (np.asarray(x, dtype=float) for x in (P, A, B, C))
    n = len(P)
    ab, ac, ap = B - A, C - A, P - A
    d1, d2 = _dot(ab, ap), _dot(ac, ap)
    bp = P - B
    d3, d4 = _dot(ab, bp), _dot(ac, bp)
    cp = P - C
    d5, d6 = _dot(ab, cp), _dot(ac, cp)
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    bary = np.zeros((n, 3))
    done = np.zeros(n, bool)

    def put(mask, b):
        nonlocal done
        m = mask & ~done
        bary[m] = b[m] if b.ndim == 2 else b
        done |= m

    with np.errstate(divide="ignore", invalid="ignore"):
        put((d1 <= 0) & (d2 <= 0), np.array([1.0, 0, 0]))                       # vertex A
        put((d3 >= 0) & (d4 <= d3), np.array([0, 1.0, 0]))                      # vertex B
        put((d6 >= 0) & (d5 <= d6), np.array([0, 0, 1.0]))                      # vertex C
        v = d1 / (d1 - d3)
        put((vc <= 0) & (d1 >= 0) & (d3 <= 0), np.c_[1 - v, v, np.zeros(n)])    # edge AB
        w = d2 / (d2 - d6)
        put((vb <= 0) & (d2 >= 0) & (d6 <= 0), np.c_[1 - w, np.zeros(n), w])    # edge AC
        w = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        put((va <= 0) & ((d4 - d3) >= 0) & ((d5 - d6) >= 0), np.c_[np.zeros(n), 1 - w, w])  # BC
        den = va + vb + vc
        v, w = vb / den, vc / den
        inside = np.c_[1 - v - w, v, w]
    ok = np.isfinite(inside).all(axis=1)
    put(ok, inside)
    if not done.all():  # degenerate triangles: best of the three clamped edges
        r = ~done
        cands = []
        for (i, X, Y) in ((0, A, B), (1, B, C), (2, C, A)):
            e = Y[r] - X[r]
            t = np.clip(_dot(P[r] - X[r], e) / np.maximum(_dot(e, e), 1e-300), 0, 1)
            b = np.zeros((r.sum(), 3))
            b[:, i], b[:, (i + 1) % 3] = 1 - t, t
            q = X[r] + t[:, None] * e
            cands.append((np.linalg.norm(P[r] - q, axis=1), b))
        k = np.argmin(np.stack([c[0] for c in cands]), axis=0)
        bary[r] = np.stack([c[1] for c in cands])[k, np.arange(r.sum())]
    points = bary[:, :1] * A + bary[:, 1:2] * B + bary[:, 2:] * C
    return points, bary


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


class SurfaceIndex:
    """Closest-point queries on a fixed surface ``V (n, 3)``, ``F (m, 3)`` (``F`` empty or
    None: a point cloud). Build once, query many times."""

    def __init__(self, V: np.ndarray, F: np.ndarray | None = None):
        self.V = np.ascontiguousarray(V, dtype=float)
        self.F = np.zeros((0, 3), np.int64) if F is None else np.ascontiguousarray(F, dtype=np.int64)
        self.is_point_cloud = len(self.F) == 0
        self.origin = 0.5 * (self.V.min(axis=0) + self.V.max(axis=0))
        if self.is_point_cloud:
            self._tree = cKDTree(self.V)
        else:
            import open3d as o3d

            self._o3d = o3d
            self._scene = o3d.t.geometry.RaycastingScene()
            self._scene.add_triangles(o3d.core.Tensor((self.V - self.origin).astype(np.float32)),
                                      o3d.core.Tensor(self.F.astype(np.uint32)))

    @cached_property
    def face_normals(self) -> np.ndarray:
        """Unit normals of the indexed triangles ``(m, 3)`` (computed once)."""
        return face_normals(self.V, self.F)

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """Unit vertex normals of the indexed surface ``(n, 3)`` (computed once; see vertex_normals)."""
        return vertex_normals(self.V, None if self.is_point_cloud else self.F)

    def query(self, P: np.ndarray) -> Closest:
        P = np.ascontiguousarray(P, dtype=float).reshape(-1, 3)
        if self.is_point_cloud:
            d, i = self._tree.query(P)
            i = np.asarray(i, dtype=np.int64)
            bary = np.zeros((len(P), 3))
            bary[:, 0] = 1.0
            return Closest(self.V[i], d, np.full(len(P), -1, np.int64), np.c_[i, i, i], bary)
        o3d = self._o3d
        r = self._scene.compute_closest_points(o3d.core.Tensor((P - self.origin).astype(np.float32)))
        face = r["primitive_ids"].numpy().astype(np.int64)
        corners = self.F[face]
        pts, bary = closest_on_triangles(P, self.V[corners[:, 0]], self.V[corners[:, 1]],
                                         self.V[corners[:, 2]])
        return Closest(pts, np.linalg.norm(P - pts, axis=1), face, corners, bary)


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit face normals ``(m, 3)`` (right-hand rule on the face order; zero for degenerate)."""
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)


def vertex_normals(V: np.ndarray, F: np.ndarray | None, k: int = 10) -> np.ndarray:
    """Unit vertex normals ``(n, 3)``: area-weighted face normals for a mesh; for a point cloud
    the PCA normal of the k nearest neighbours, oriented away from the centroid (a heuristic)."""
    V = np.asarray(V, dtype=float)
    if F is None or len(F) == 0:
        _, idx = cKDTree(V).query(V, k=min(k, len(V)))
        Q = V[idx] - V[idx].mean(axis=1, keepdims=True)
        _, _, vt = np.linalg.svd(Q, full_matrices=False)
        N = vt[:, -1]
        N *= np.where(_dot(N, V - V.mean(axis=0)) < 0, -1.0, 1.0)[:, None]
        return N
    F = np.asarray(F, dtype=np.int64)
    A = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])  # 2·area·normal
    # Σ over the faces at each vertex, corner 0, 1 then 2 in face order (np.add.at's order, so
    # the same sums to the bit), by bincount, which is faster than np.add.at
    idx = F.T.ravel()
    N = np.stack([np.bincount(idx, np.tile(A[:, d], 3), minlength=len(V)) for d in range(3)], axis=1)
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
