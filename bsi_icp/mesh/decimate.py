"""Quadric decimation, and values on a decimated copy carried back to the full mesh.

Spectral quantities (Laplace–Beltrami eigenpairs, heat kernel signatures, functional maps) are
smooth at the scale of a few hundred eigenfunctions, so they can be computed on a copy of a
few thousand vertices: a function ``u`` on the copy ``(V_d, F_d)`` is read at a full-resolution
vertex x as ``u(x) = Σ_c β_c u(corner_c)``, with β the barycentric coordinates of x's closest
point on the copy.
"""

from __future__ import annotations

import numpy as np


def decimate(V: np.ndarray, F: np.ndarray, vertices: int) -> tuple[np.ndarray, np.ndarray]:
    """Quadric decimation (open3d) to about ``vertices`` vertices: ``(V_d (n_d, 3), F_d (f_d,
    3))``; the mesh itself if it has no more."""
    if len(V) <= vertices:
        return np.asarray(V, float), np.asarray(F, np.int64)
    import open3d as o3d

    m = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(V, float)),
                                  o3d.utility.Vector3iVector(np.asarray(F, np.int32)))
    m = m.simplify_quadric_decimation(2 * vertices)   # a closed surface has about twice as many faces
    m.remove_degenerate_triangles()
    m.remove_unreferenced_vertices()
    return np.asarray(m.vertices, float), np.asarray(m.triangles, np.int64)


def carry_back(V: np.ndarray, Vd: np.ndarray, Fd: np.ndarray, values: np.ndarray) -> np.ndarray:
    """``values (n_d, …)`` on the copy ``(Vd, Fd)`` interpolated at the points ``V (n, 3)``
    (module docstring): ``(n, …)``."""
    from .closest import SurfaceIndex

    c = SurfaceIndex(Vd, Fd).query(V)
    values = np.asarray(values, float)
    return np.einsum("nc,nc...->n...", c.bary, values[c.corners])
