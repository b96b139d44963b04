"""Self-intersections of a triangle surface: pairs of triangles that share no vertex and
intersect. Candidates are the faces pymeshlab's ``compute_selection_by_self_intersections_per_face``
selects (a uniform-grid search); the pairs among them are found by open3d's
``get_self_intersecting_triangles``, which is quadratic and so only sees the candidates."""

from __future__ import annotations

import numpy as np


def self_intersecting_faces(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Indices of the triangles that intersect another one, ``(q,)``."""
    import pymeshlab as ml

    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=np.asarray(V, float), face_matrix=np.asarray(F, np.int32)))
    ms.apply_filter("compute_selection_by_self_intersections_per_face")
    return np.flatnonzero(ms.current_mesh().face_selection_array())


def self_intersecting_pairs(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Pairs ``(p, 2)`` of intersecting triangles, each sorted, rows sorted."""
    import open3d as o3d

    F = np.asarray(F, dtype=np.int64)
    cand = self_intersecting_faces(V, F)
    if len(cand) < 2:
        return np.zeros((0, 2), np.int64)
    # only the candidates' vertices: open3d's cost grows with the vertex count too
    used, local = np.unique(F[cand], return_inverse=True)
    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(V, float)[used]),
                                  o3d.utility.Vector3iVector(local.reshape(-1, 3).astype(np.int32)))
    p = np.asarray(m.get_self_intersecting_triangles(), dtype=np.int64).reshape(-1, 2)
    p = np.sort(cand[p], axis=1)
    return np.unique(p, axis=0) if len(p) else p


def self_intersections_new(V0: np.ndarray, V1: np.ndarray, F: np.ndarray) -> int:
    """Number of triangle pairs that intersect on V1 and did not on V0."""
    p1 = self_intersecting_pairs(V1, F)
    if len(p1) == 0:
        return 0
    p0 = self_intersecting_pairs(V0, F)
    if len(p0) == 0:
        return len(p1)
    key = lambda p: p[:, 0] * (int(np.max(F)) + 1) + p[:, 1]  # noqa: E731
    return int((~np.isin(key(p1), key(p0))).sum())
