"""Closest points on a triangle mesh (or a point cloud), as barycentric coordinates.

``SurfaceIndex(V, F)`` is built once per surface (a bounding-volume hierarchy of the
triangles, mesh.bvh, for a mesh; a ``cKDTree`` for a point cloud) and answers ``query(P)``:
for each query point its closest point on the surface ``c = Σ_k β_k V[corners_k]``, the
triangle id, the barycentrics ``β (n, 3)`` (β ≥ 0, Σβ = 1) and the distance, all exact in
float64. Because c is a fixed combination of three vertices, a closest point on a surface that
moves with its vertices stays linear in them. ``moved(V)`` is the index of the same triangles
at new vertex positions: the hierarchy is kept and only its boxes are recomputed (0.5–2 ms
against 13–19 ms for a new one on the human source: the deformed source, matched again at
every ICP iteration).
``within(P, r)`` says which points lie within r of the surface, visiting only the boxes
nearer than r.

For a point cloud the closest point is the nearest sample: ``corners = (i, i, i)``,
``β = (1, 0, 0)``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numba import njit
from scipy.spatial import cKDTree

from ..metrics import triangle_cross
from . import bvh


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
        """Per-vertex ``values (n_V, ...)`` interpolated at the closest points: ``(n, ...)``,
        Σ_k bary[:, k] values[corners[:, k]]; float64 values by one compiled pass (a twentieth
        of the time of the three gathered products on the human pair's signatures, the same
        sums to the bit)."""
        values = np.asarray(values)
        if values.dtype != np.float64 or len(values) == 0:
            b = self.bary.reshape(self.bary.shape + (1,) * (values.ndim - 1))
            return (b[:, 0] * values[self.corners[:, 0]] + b[:, 1] * values[self.corners[:, 1]]
                    + b[:, 2] * values[self.corners[:, 2]])
        flat = np.ascontiguousarray(values.reshape(len(values), -1))
        out = np.empty((len(self.bary), flat.shape[1]))
        _interpolate(np.ascontiguousarray(self.bary, dtype=np.float64),
                     np.ascontiguousarray(self.corners, dtype=np.int64), flat, out)
        return out.reshape((len(self.bary),) + values.shape[1:])


@njit(cache=True)
def _interpolate(bary, corners, values, out):
    for i in range(len(bary)):
        a, b, c = corners[i, 0], corners[i, 1], corners[i, 2]
        u, v, w = bary[i, 0], bary[i, 1], bary[i, 2]
        for d in range(values.shape[1]):
            out[i, d] = u * values[a, d] + v * values[b, d] + w * values[c, d]


def _dot(a, b):
    return np.einsum("ij,ij->i", a, b)


class SurfaceIndex:
    """Closest-point queries on a fixed surface ``V (n, 3)``, ``F (m, 3)`` (``F`` empty or
    None: a point cloud). Build once, query many times."""

    def __init__(self, V: np.ndarray, F: np.ndarray | None = None, hierarchy: bvh.Hierarchy | None = None):
        self.V = np.ascontiguousarray(V, dtype=float)
        self.F = np.zeros((0, 3), np.int64) if F is None else np.ascontiguousarray(F, dtype=np.int64)
        self.is_point_cloud = len(self.F) == 0
        if self.is_point_cloud:
            self._tree = cKDTree(self.V)
        else:
            self._bvh = bvh.build(self.V, self.F) if hierarchy is None else hierarchy

    def moved(self, V: np.ndarray) -> "SurfaceIndex":
        """The index of the same faces with their vertices at ``V (n, 3)``: the hierarchy kept,
        its boxes refitted (a point cloud is indexed anew)."""
        if self.is_point_cloud:
            return SurfaceIndex(V, None)
        V = np.ascontiguousarray(V, dtype=float)
        if V.shape != self.V.shape:
            raise ValueError(f"moved: {V.shape} vertices for an index of {self.V.shape}")
        return SurfaceIndex(V, self.F, bvh.refit(self._bvh, V, self.F))

    @cached_property
    def face_normals(self) -> np.ndarray:
        """Unit normals of the indexed triangles ``(m, 3)`` (computed once)."""
        return face_normals(self.V, self.F)

    @cached_property
    def vertex_normals(self) -> np.ndarray:
        """Unit vertex normals of the indexed surface ``(n, 3)`` (computed once; see vertex_normals)."""
        return vertex_normals(self.V, None if self.is_point_cloud else self.F)

    def query(self, P: np.ndarray, hint: np.ndarray | None = None) -> Closest:
        """The closest surface point of each of ``P (q, 3)``. ``hint (q,)``: a triangle per
        point (−1: none; ignored for a point cloud) whose distance bounds the search from the
        start, e.g. the last match of a moving point: the same result, found sooner."""
        P = np.ascontiguousarray(P, dtype=float).reshape(-1, 3)
        if self.is_point_cloud:
            d, i = self._tree.query(P)
            i = np.asarray(i, dtype=np.int64)
            bary = np.zeros((len(P), 3))
            bary[:, 0] = 1.0
            return Closest(self.V[i], d, np.full(len(P), -1, np.int64), np.c_[i, i, i], bary)
        face, bary, pts, dist = bvh.query(self._bvh, P, hint=hint)
        return Closest(pts, dist, face, self.F[face], bary)

    def within(self, P: np.ndarray, radius: float) -> np.ndarray:
        """``(q,)`` bool: whether each of ``P (q, 3)`` lies within ``radius`` of the surface."""
        P = np.ascontiguousarray(P, dtype=float).reshape(-1, 3)
        if self.is_point_cloud:
            return self._tree.query(P, distance_upper_bound=np.nextafter(radius, np.inf))[0] <= radius
        return bvh.query(self._bvh, P, radius=radius)[3] <= radius


def _unit_rows(N: np.ndarray) -> np.ndarray:
    return N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)


def _vertex_sums(A: np.ndarray, F: np.ndarray, n: int) -> np.ndarray:
    # Σ over the faces at each vertex, corner 0, 1 then 2 in face order (np.add.at's order, so
    # the same sums to the bit), by bincount, which is faster than np.add.at
    idx = F.T.ravel()
    return np.stack([np.bincount(idx, np.tile(A[:, d], 3), minlength=n) for d in range(3)], axis=1)


def face_normals(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Unit face normals ``(m, 3)`` (right-hand rule on the face order; zero for degenerate)."""
    return _unit_rows(triangle_cross(V, F))


def mesh_normals(V: np.ndarray, F: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(face_normals (m, 3), vertex_normals (n, 3))`` of a mesh from one cross product per
    face, the same as the two functions."""
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    A = triangle_cross(V, F)
    return _unit_rows(A), _unit_rows(_vertex_sums(A, F, len(V)))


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
    return _unit_rows(_vertex_sums(triangle_cross(V, F), F, len(V)))
