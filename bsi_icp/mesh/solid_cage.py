"""A cage that fills a watertight surface S and contains every one of its vertices.

On a regular grid of cell size h, the kept cells are those whose centre lies inside S
(ray-cast occupancy) and those that hold a vertex of S. Each kept cell is split into its six
Kuhn tets (mesh.generate's split: the mesh is conforming and positively oriented). Every
vertex of S lies in the cell it was binned into, so the cage contains all of them by
construction (mesh.embedding.locate checks it). Two parts of S closer than about one cell
share cells, so h sets how close two limbs may come and still move apart; h is found by
bisection so that the tet count is within a few percent of the target.
"""

from __future__ import annotations

import numpy as np

from ..errors import MeshError
from .cage import _bisect_cell_size, _cells_to_tets, _check_surface, _closed_volume, _grid, boundary_edges


def _kept_cells(V, scene, origin, lo0, hi0, h):
    import open3d as o3d

    lo, n = _grid(lo0 - h, hi0 + h, h)
    if np.prod(n) > 4e6:
        return None
    idx = np.floor((V - lo) / h).astype(np.int64)
    flat = np.ravel_multi_index(idx.T, tuple(n))
    gi, gj, gk = np.meshgrid(*(np.arange(x) for x in n), indexing="ij")
    centres = lo + (np.c_[gi.ravel(), gj.ravel(), gk.ravel()] + 0.5) * h
    occ = scene.compute_occupancy(o3d.core.Tensor((centres - origin).astype(np.float32))).numpy() > 0.5
    occ[flat] = True
    return np.argwhere(occ.reshape(tuple(n))), lo, n


def solid_cage(V: np.ndarray, F: np.ndarray, target_tets: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """Tets ``CV (n, 3)``, ``CT (m, 4)`` of the grid cells inside the watertight surface
    ``V (n_S, 3)``, ``F (f, 3)`` or holding one of its vertices (module docstring).

    Parameters
    ----------
    V, F : (n_S, 3) float, (f, 3) int
        A watertight triangle surface.
    target_tets : int
        Wanted number of tets (six per cell).

    Returns
    -------
    (n, 3) float, (m, 4) int
        A conforming, positively oriented tet mesh that contains every vertex of S.
    """
    import open3d as o3d

    from .embedding import locate

    V, F = _check_surface(V, F)
    nb = boundary_edges(F)
    if nb:
        raise MeshError(f"the surface is open ({nb} boundary edges): a solid cage needs a watertight "
                        f"surface; use the enclosing cage instead")
    if target_tets < 6:
        raise MeshError(f"target_tets must be at least 6, got {target_tets}")
    origin = V.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((V - origin).astype(np.float32)), o3d.core.Tensor(F.astype(np.uint32)))
    lo0, hi0 = V.min(axis=0), V.max(axis=0)

    def count(h):
        k = _kept_cells(V, scene, origin, lo0, hi0, h)
        return np.inf if k is None else 6 * len(k[0])

    vol = abs(_closed_volume(V, F))
    h0 = (vol * 6 / target_tets) ** (1 / 3) if vol > 0 else float(np.linalg.norm(hi0 - lo0)) / 10
    h = _bisect_cell_size(count, target_tets, h0)
    ijk, lo, n = _kept_cells(V, scene, origin, lo0, hi0, h)
    CV, CT = _cells_to_tets(ijk, lo, n, h)
    tet, _ = locate(CV, CT, V, tol=1e-10)
    if (tet < 0).any():  # a vertex on the grid's outer face after rounding: not expected
        raise MeshError(f"{int((tet < 0).sum())} surface vertices are outside the solid cage "
                        f"(first is vertex {int(np.flatnonzero(tet < 0)[0])})")
    return CV, CT
