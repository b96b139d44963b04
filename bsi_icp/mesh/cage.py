"""Tet cages for a surface S: an *enclosing* cage (space warping) and an *interior* cage
(articulation), with a size given as a target tet count.

enclosing_cage, method "voxel" (default): the Kuhn-subdivided cells (6 tets each, generate.box's
split, so the mesh is conforming and positively oriented) of a regular grid that lie within
``margin·diag + (√3/2)h`` of S, h the cell size. The kept region therefore contains every
point within ``margin·diag`` of S, which works for open surfaces. h is found by bisection so
that the tet count is within a few percent of the target. Method "tetwild": pytetwild on the
bounding box of S grown by the margin (isotropic tets, slower, count within about ±30%).

interior_cage: pytetwild on a watertight S (decimated first with pymeshlab so that the cage
resolution, not the surface's, sets the cost), or method "voxel": the grid cells whose eight
corners are inside S. Surface points outside it are embedded by moving least squares
(mesh.embedding.embed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import MeshError
from .closest import SurfaceIndex
from .generate import _KUHN, _orient


def _check_surface(V, F) -> tuple[np.ndarray, np.ndarray]:
    V = np.ascontiguousarray(V, dtype=float)
    F = np.ascontiguousarray(F, dtype=np.int64)
    if V.ndim != 2 or V.shape[1] != 3 or len(V) < 3:
        raise MeshError(f"a cage needs a surface with vertices of shape (n >= 3, 3), got {V.shape}")
    if F.ndim != 2 or F.shape[1] != 3 or len(F) == 0:
        raise MeshError(f"a cage needs a triangle surface, got faces of shape {F.shape}")
    if not np.isfinite(V).all():
        raise MeshError("the surface has NaN or infinite vertex coordinates")
    if F.min() < 0 or F.max() >= len(V):
        raise MeshError(f"the surface has faces indexing past its {len(V)} vertices")
    return V, F


def _diag(V) -> float:
    return float(np.linalg.norm(np.ptp(V, axis=0)))


# ------------------------------------------------------------------------- grid cages
def _grid(lo, hi, h):
    n = np.maximum(1, np.ceil((hi - lo) / h - 1e-9).astype(int))
    # centre the grid on the box, shifted by odd fractions of h so that grid planes are
    # unlikely to pass exactly through surface vertices (quantized coordinates)
    lo = 0.5 * (lo + hi) - 0.5 * n * h - np.array([0.1373, 0.2917, 0.0731]) * h
    return lo, n + 1


def _cell_centres(lo, n, h):
    i, j, k = np.meshgrid(np.arange(n[0]), np.arange(n[1]), np.arange(n[2]), indexing="ij")
    ijk = np.c_[i.ravel(), j.ravel(), k.ravel()]
    return ijk, lo + (ijk + 0.5) * h


def _cells_to_tets(ijk, lo, n, h):
    """Kuhn tets of the given grid cells, vertices compacted: ``(CV, CT)``."""
    def vid(a, b, c):
        return (a * (n[1] + 1) + b) * (n[2] + 1) + c

    i, j, k = ijk.T
    corners = np.stack([vid(i + (c >> 2 & 1), j + (c >> 1 & 1), k + (c & 1)) for c in range(8)], axis=1)
    T = corners[:, _KUHN].reshape(-1, 4)
    used, T = np.unique(T, return_inverse=True)
    T = T.reshape(-1, 4)
    a, rem = np.divmod(used, (n[1] + 1) * (n[2] + 1))
    b, c = np.divmod(rem, n[2] + 1)
    V = lo + np.c_[a, b, c] * h
    return V, _orient(V, T)


@dataclass(frozen=True)
class GridCells:
    """Kept cells ``ijk (c, 3)`` of the grid with origin ``lo (3,)``, ``n (3,)`` cells per axis
    and cell size ``h``; :meth:`tets` is their Kuhn tet mesh.

    The Kuhn split of every cell (generate._KUHN, diagonal from corner 0 to corner 7) is the
    arrangement of the planes x_i ∈ hℤ and x_i − x_j ∈ hℤ about ``lo``. The grid of size 2h on
    the same origin has a subset of those planes, so each tet of a cell lies inside one tet of
    its parent cell (:meth:`parents`): a map affine on the parents' tets is affine on the
    children's, with the parent's Jacobian.
    """

    ijk: np.ndarray
    lo: np.ndarray
    n: np.ndarray
    h: float

    def tets(self) -> tuple[np.ndarray, np.ndarray]:
        """``(CV (v, 3), CT (6 c, 4))``: the cells' Kuhn tets, positively oriented."""
        return _cells_to_tets(self.ijk, self.lo, self.n, self.h)

    def parents(self) -> "GridCells":
        """The cells of the grid of size 2h (same origin) that hold a kept cell."""
        return GridCells(np.unique(self.ijk // 2, axis=0), self.lo, (np.asarray(self.n) + 1) // 2, 2.0 * self.h)


def _bisect_cell_size(count, target, h0):
    """Cell size h with ``count(h)`` (decreasing in h) closest to target, by bisection on log h."""
    lo, hi = h0 / 8, h0 * 8
    best = None
    for _ in range(40):
        h = np.sqrt(lo * hi)
        c = count(h)
        if best is None or abs(c - target) < abs(best[1] - target):
            best = (h, c)
        if abs(c - target) <= 0.02 * target or hi / lo < 1 + 1e-4:
            break
        if c > target:
            lo = h
        else:
            hi = h
    return best[0]


def _voxel_enclosing(V, F, target_tets, margin):
    return voxel_enclosing_cells(V, F, target_tets, margin).tets()


def voxel_enclosing_cells(V: np.ndarray, F: np.ndarray, target_tets: int, margin: float) -> GridCells:
    """The grid cells of the voxel enclosing cage (module docstring), about ``target_tets``/6 of them."""
    index = SurfaceIndex(V, F)
    diag = _diag(V)
    pad = margin * diag
    lo0, hi0 = V.min(axis=0), V.max(axis=0)

    def kept(h):
        lo, n = _grid(lo0 - pad - h, hi0 + pad + h, h)
        if np.prod(n) > 4e6:
            return None
        ijk, c = _cell_centres(lo, n, h)
        return ijk[index.within(c, pad + 0.5 * np.sqrt(3) * h)], lo, n

    def count(h):
        k = kept(h)
        return np.inf if k is None else 6 * len(k[0])

    # first guess: a shell of thickness 2·pad over the surface area
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
    h0 = max((6 * 2 * (pad + 0.01 * diag) * area / target_tets) ** (1 / 3), 1e-6 * diag)
    h = _bisect_cell_size(count, target_tets, h0)
    ijk, lo, n = kept(h)
    return GridCells(ijk, lo, n, h)


# ----------------------------------------------------------------------- tetwild cages
# fTetWild's tets come out smaller than its ideal edge length: regular tets of edge L would
# number vol·6√2/L³, and it makes about 2.4 times that (human test_source, 3 000 tets wanted)
_TETWILD_EDGE = 2.4 ** (1 / 3)


def _tetwild(V, F, target_tets, epsilon=1e-3, tries=3):
    """pytetwild with the edge length adjusted until the tet count is within 30% of target."""
    import pytetwild

    diag = _diag(V)
    vol = abs(_closed_volume(V, F))
    L = _TETWILD_EDGE * (vol * 6 * np.sqrt(2) / target_tets) ** (1 / 3) if vol > 0 else 0.1 * diag
    best = None
    for _ in range(tries):
        TV, TT = _quiet_tetwild(pytetwild, V, F, L, epsilon)
        m = len(TT)
        if best is None or abs(m - target_tets) < abs(len(best[1]) - target_tets):
            best = (np.asarray(TV, float), np.asarray(TT, np.int64))
        if m == 0 or abs(m - target_tets) <= 0.3 * target_tets:
            break
        L *= (m / target_tets) ** (1 / 3)
    TV, TT = best
    if len(TT) == 0:
        raise MeshError("tetwild produced no tets for this surface; try the voxel method")
    used, TT = np.unique(TT, return_inverse=True)
    return TV[used], _orient(TV[used], TT.reshape(-1, 4))


def _quiet_tetwild(pytetwild, V, F, L, epsilon):
    """pytetwild.tetrahedralize, removing the ``__tracked_surface.stl`` fTetWild leaves in the
    working directory."""
    from pathlib import Path

    junk = Path("__tracked_surface.stl")
    existed = junk.exists()
    try:
        # the optimization stops at a conformal AMIPS energy of 30 (fTetWild's default 10) and
        # after 20 passes (default 80): a cage needs valid, not optimal, tets, and this halves
        # the cage's time
        return pytetwild.tetrahedralize(V, F.astype(np.int32), edge_length_abs=float(L),
                                        epsilon=epsilon, num_threads=1, quiet=True,
                                        stop_energy=30.0, num_opt_iter=20)
    finally:
        if not existed:
            junk.unlink(missing_ok=True)


def _closed_volume(V, F):
    return float(np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() / 6.0)


def _box_surface(lo, hi):
    c = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
    F = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                  [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    return c, F


# --------------------------------------------------------------------------- public
def enclosing_cage(V: np.ndarray, F: np.ndarray, target_tets: int = 3000, margin: float = 0.05,
                   seed: int = 0, method: str = "voxel") -> tuple[np.ndarray, np.ndarray]:
    """A tet mesh ``CV (n, 3)``, ``CT (m, 4)`` of a region containing S with a margin of
    ``margin × (bbox diagonal of S)``; every vertex of S lies strictly inside. Positively
    oriented, non-degenerate. ``seed`` is accepted for API symmetry (both methods are
    deterministic)."""
    V, F = _check_surface(V, F)
    if target_tets < 6:
        raise MeshError(f"target_tets must be at least 6, got {target_tets}")
    if not margin > 0:
        raise MeshError(f"the cage margin must be positive, got {margin}")
    if method == "voxel":
        CV, CT = _voxel_enclosing(V, F, target_tets, margin)
    elif method == "tetwild":
        pad = margin * _diag(V)
        CV, CT = _tetwild(*_box_surface(V.min(axis=0) - pad, V.max(axis=0) + pad), target_tets)
    else:
        raise MeshError(f"unknown enclosing cage method '{method}'; use 'voxel' or 'tetwild'")
    from .embedding import locate

    # the margin keeps S off the cage boundary; a vertex on a face shared by two tets is fine
    tet, _ = locate(CV, CT, V, tol=1e-10)
    if (tet < 0).any():
        raise MeshError(f"{int((tet < 0).sum())} surface vertices are not inside the "
                        f"cage (first is vertex {int(np.flatnonzero(tet < 0)[0])}); "
                        f"increase the margin")
    return CV, CT


def boundary_edges(F: np.ndarray) -> int:
    """Number of edges used by exactly one face."""
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    _, cnt = np.unique(E, axis=0, return_counts=True)
    return int((cnt == 1).sum())


def interior_cage(V: np.ndarray, F: np.ndarray, target_tets: int = 3000,
                  method: str = "tetwild") -> tuple[np.ndarray, np.ndarray]:
    """A tet mesh filling the inside of a watertight S (about ``target_tets`` tets).
    An open S raises MeshError."""
    V, F = _check_surface(V, F)
    nb = boundary_edges(F)
    if nb:
        raise MeshError(f"the surface is open ({nb} boundary edges): an interior cage needs a "
                        f"watertight surface; use the enclosing cage instead")
    if method == "tetwild":
        SV, SF = _decimate(V, F, max(400, target_tets // 2))
        return _tetwild(SV, SF, target_tets, epsilon=2e-3)
    if method == "voxel":
        return _voxel_interior(V, F, target_tets)
    raise MeshError(f"unknown interior cage method '{method}'; use 'tetwild' or 'voxel'")


def _decimate(V, F, faces):
    if len(F) <= faces:
        return V, F
    import pymeshlab as ml

    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32)))
    ms.apply_filter("meshing_decimation_quadric_edge_collapse", targetfacenum=int(faces),
                    preservetopology=True, preserveboundary=True)
    m = ms.current_mesh()
    return np.asarray(m.vertex_matrix(), float), np.asarray(m.face_matrix(), np.int64)


def _voxel_interior(V, F, target_tets):
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    origin = V.mean(axis=0)
    scene.add_triangles(o3d.core.Tensor((V - origin).astype(np.float32)),
                        o3d.core.Tensor(F.astype(np.uint32)))
    lo0, hi0 = V.min(axis=0), V.max(axis=0)

    def kept(h):
        lo, n = _grid(lo0, hi0, h)
        if np.prod(n) > 4e6:
            return None
        gi, gj, gk = np.meshgrid(*(np.arange(x + 1) for x in n), indexing="ij")
        P = lo + np.c_[gi.ravel(), gj.ravel(), gk.ravel()] * h
        inside = scene.compute_occupancy(o3d.core.Tensor((P - origin).astype(np.float32))).numpy() > 0.5
        inside = inside.reshape(n + 1)
        cell = np.ones(tuple(n), bool)
        for c in range(8):
            a, b, e = c >> 2 & 1, c >> 1 & 1, c & 1
            cell &= inside[a:a + n[0], b:b + n[1], e:e + n[2]]
        return np.argwhere(cell), lo, n

    def count(h):
        k = kept(h)
        return np.inf if k is None else 6 * len(k[0])

    h0 = (abs(_closed_volume(V, F)) * 6 / target_tets) ** (1 / 3)
    h = _bisect_cell_size(count, target_tets, h0)
    ijk, lo, n = kept(h)
    if len(ijk) == 0:
        raise MeshError("no grid cell fits inside the surface; raise target_tets")
    return _cells_to_tets(ijk, lo, n, h)
