"""A cage that fills a closed surface S and contains every one of its vertices.

On a regular grid of cell size h, the kept cells are those whose centre lies inside S
(ray-cast occupancy), those that hold a vertex of S and those an edge of S crosses, with the
cells that join two of the latter through faces, so that the cage is a 3-manifold along S
(no surface triangle spans two cells that touch only at an edge or a corner, where the map
could hinge). Each kept cell is split into its six
Kuhn tets (mesh.generate's split: the mesh is conforming and positively oriented). Every
vertex of S lies in the cell it was binned into, so the cage contains all of them by
construction (mesh.embedding.locate checks it). A surface with only small holes (mesh.holes)
is closed for the occupancy test alone. Two parts of S closer than about one cell
share cells, so h sets how close two limbs may come and still move apart; h is found by
bisection so that the tet count is within a few percent of the target.
"""

from __future__ import annotations

import numpy as np

from ..errors import MeshError
from .cage import GridCells, _bisect_cell_size, _check_surface, _closed_volume, _grid, boundary_edges
from .holes import close_small_holes


def _edge_cells(V: np.ndarray, E: np.ndarray, lo: np.ndarray, h: float) -> np.ndarray:
    """``(c, 3)`` cell indices of the points of the segments ``E (e, 2)`` between vertices of
    ``V``, sampled every h/4, and of the cells that join consecutive samples' cells through
    faces (all the cells of the box between two cells that differ in more than one index)."""
    a, b = V[E[:, 0]], V[E[:, 1]]
    m = np.ceil(np.linalg.norm(b - a, axis=1) / (0.25 * h)).astype(np.int64) + 1   # samples per edge
    e = np.repeat(np.arange(len(E)), m)
    first = np.repeat(np.cumsum(m) - m, m)
    t = (np.arange(len(e)) - first) / np.repeat(m - 1, m)
    P = a[e] + t[:, None] * (b[e] - a[e])
    c = np.floor((P - lo) / h).astype(np.int64)
    step = np.flatnonzero(e[1:] == e[:-1])                  # consecutive samples of one edge
    c0, d = c[step], c[step + 1] - c[step]
    diag = np.abs(d).sum(axis=1) > 1
    c0, d = c0[diag], d[diag]
    corners = np.array([[i >> 2 & 1, i >> 1 & 1, i & 1] for i in range(8)])
    box = (c0[:, None, :] + corners[None] * d[:, None, :]).reshape(-1, 3)
    return np.concatenate([c, box])


def _kept_cells(V, scene, origin, lo0, hi0, h, E):
    import open3d as o3d

    lo, n = _grid(lo0 - h, hi0 + h, h)
    if np.prod(n) > 4e6:
        return None
    idx = np.floor((V - lo) / h).astype(np.int64)
    # the cells S passes through, face-connected, so the cage is a 3-manifold about S
    idx = np.concatenate([idx, _edge_cells(V, E, lo, h)])
    flat = np.ravel_multi_index(idx.T, tuple(n))
    gi, gj, gk = np.meshgrid(*(np.arange(x) for x in n), indexing="ij")
    centres = lo + (np.c_[gi.ravel(), gj.ravel(), gk.ravel()] + 0.5) * h
    occ = scene.compute_occupancy(o3d.core.Tensor((centres - origin).astype(np.float32))).numpy() > 0.5
    occ[flat] = True
    return np.argwhere(occ.reshape(tuple(n))), lo, n


def solid_cells(V: np.ndarray, F: np.ndarray, target_tets: int = 3000) -> GridCells:
    """The grid cells of the solid cage of the watertight ``V (n_S, 3)``, ``F (f, 3)`` (module
    docstring), about ``target_tets``/6 of them."""
    import open3d as o3d

    V, F = _check_surface(V, F)
    closed = close_small_holes(V, F)   # the occupancy's copy: small holes fanned shut
    if closed is None:
        raise MeshError(f"the surface is open ({boundary_edges(F)} boundary edges, not only small holes): a solid "
                        f"cage needs a closed surface; use the enclosing cage instead")
    VC, FC = closed
    if target_tets < 6:
        raise MeshError(f"target_tets must be at least 6, got {target_tets}")
    origin = V.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((VC - origin).astype(np.float32)), o3d.core.Tensor(FC.astype(np.uint32)))
    lo0, hi0 = V.min(axis=0), V.max(axis=0)

    E = np.unique(np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1), axis=0)

    def count(h):
        k = _kept_cells(V, scene, origin, lo0, hi0, h, E)
        return np.inf if k is None else 6 * len(k[0])

    vol = abs(_closed_volume(VC, FC))
    h0 = (vol * 6 / target_tets) ** (1 / 3) if vol > 0 else float(np.linalg.norm(hi0 - lo0)) / 10
    h = _bisect_cell_size(count, target_tets, h0)
    ijk, lo, n = _kept_cells(V, scene, origin, lo0, hi0, h, E)
    return GridCells(ijk, lo, n, h)


def solid_cage(V: np.ndarray, F: np.ndarray, target_tets: int = 3000) -> tuple[np.ndarray, np.ndarray]:
    """Tets ``CV (n, 3)``, ``CT (m, 4)`` of the solid cage's grid cells (:func:`solid_cells`)
    of the watertight surface ``V (n_S, 3)``, ``F (f, 3)``.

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
    from .embedding import locate

    V, F = _check_surface(V, F)
    CV, CT = solid_cells(V, F, target_tets).tets()
    tet, _ = locate(CV, CT, V, tol=1e-10)
    if (tet < 0).any():  # a vertex on the grid's outer face after rounding: not expected
        raise MeshError(f"{int((tet < 0).sum())} surface vertices are outside the solid cage "
                        f"(first is vertex {int(np.flatnonzero(tet < 0)[0])})")
    return CV, CT
