"""Intrinsic vertex correspondences S → T by a functional map refined with ZoomOut.

A functional map C (k_T × k_S) takes functions on S, written in S's first k_S Laplace–Beltrami
eigenfunctions Φ_S, to functions on T in Φ_T (Ovsjanikov et al. 2012). It is fitted to wave
kernel signatures with Laplacian commutativity and an orientation-preserving term (Ren et al.
2018), which tells a body from its mirror image: the intrinsic descriptors alone cannot, since a
left–right reflection is an isometry. ZoomOut (Melzi et al. 2019) then alternates the vertex map
and C while the basis grows from ``k_init`` to ``k_max`` eigenfunctions. pyFM
(:mod:`pyFM.functional`, MIT) computes the spectra, the descriptors, the fit and ZoomOut.

The computation runs on quadric-decimated copies of S and T (at most ``vertices`` each); a
vertex of S takes the match of its nearest decimated vertex. Both directions of the final map
are read from the spectral embeddings (S vertex i → the T vertex f(i) nearest to Φ_S[i] Cᵀ,
and g back). Two tests say which matches to trust:

- cycle consistency: e_i = ‖x_i − x_{g(f(i))}‖ / diag(S);
- geodesic consistency: ``anchors`` vertices a_j of S spread by farthest point sampling,
  with heat-method geodesic distances d_S from them and d_T from their matches (potpourri3d).
  A pair (i, j) disagrees when |d_S(i, a_j) − d_T(f(i), f(a_j))| > 0.2·max(both) + 0.02·D,
  D the largest anchor distance on S. The anchor that disagrees with the most others is dropped
  until each disagrees with under 10 % of those left: a limb matched to the wrong limb keeps
  its own distances but not those to the rest of the body. ι_i is the fraction of the kept
  anchors vertex i disagrees with.

    confidence_i = exp(−(e_i / τ)²) · exp(−(ι_i / 0.1)²),   τ = ``cycle_tolerance``.

The kept anchors are the map's landmarks. A map that turns most triangles of S over
(``orientation_kept`` < 1/2, measured with T's vertex normals) is the mirror image, and one that
keeps fewer than half of the anchors is not a consistent map (a target that covers only part
of S gives such maps): every confidence is then 0, with no landmarks.
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from .closest import vertex_normals
from .decimate import decimate


@dataclass
class PointMap:
    """Per source vertex: ``target_vertex (n_S,)`` (a vertex of T), ``target_point (n_S, 3)``
    (its position), ``cycle_error (n_S,)`` (e_i, relative to S's diagonal) and ``confidence
    (n_S,)`` in [0, 1]; ``orientation_kept`` the fraction of S's (decimated) triangles whose
    image keeps its orientation against T's normals; ``seconds`` the time taken."""

    target_vertex: np.ndarray
    target_point: np.ndarray
    cycle_error: np.ndarray
    confidence: np.ndarray
    orientation_kept: float
    seconds: float
    landmarks: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))   # (L,) source vertices
    inconsistency: np.ndarray | None = None   # (n_S,) ι_i

    @property
    def confident_fraction(self) -> float:
        """The fraction of source vertices whose confidence is at least 1/2."""
        return float(np.mean(self.confidence >= 0.5))


def preload() -> None:
    """Import what :func:`intrinsic_map` needs (pyFM, with scikit-learn and scipy.stats; open3d for
    the decimation; potpourri3d): about a second, which a forked child spends before its
    arguments arrive (registration.background)."""
    import open3d  # noqa: F401
    import potpourri3d  # noqa: F401
    import pyFM.functional  # noqa: F401
    import pyFM.mesh  # noqa: F401


def orientation_kept(SV, SF, TV, TF, f) -> float:
    """Fraction of triangles (a, b, c) of S whose image (f(a), f(b), f(c)) on T has a normal
    along T's vertex normals there (triangles collapsed to fewer than three vertices skipped)."""
    tri = f[SF]
    ok = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    tri = tri[ok]
    if len(tri) == 0:
        return 0.0
    n = np.cross(TV[tri[:, 1]] - TV[tri[:, 0]], TV[tri[:, 2]] - TV[tri[:, 0]])
    vn = vertex_normals(TV, TF)[tri].sum(axis=1)
    return float(np.mean(np.einsum("ij,ij->i", n, vn) > 0))


def intrinsic_map(SV: np.ndarray, SF: np.ndarray, TV: np.ndarray, TF: np.ndarray, vertices: int = 1500,
                  k_init: int = 20, k_max: int = 80, n_descr: int = 50, w_orient: float = 1.0,
                  cycle_tolerance: float = 0.03, anchors: int = 200) -> PointMap:
    """The vertex map S → T of a functional map refined by ZoomOut (module docstring).

    Parameters
    ----------
    SV, SF : the source surface (n_S, 3), (f_S, 3)
    TV, TF : the target surface (n_T, 3), (f_T, 3) (a mesh: the map needs T's Laplacian)
    vertices : decimate each surface to about this many vertices first
    k_init, k_max : the functional map's size when fitted, and after ZoomOut (steps of 5)
    n_descr : wave kernel signatures per vertex
    w_orient : weight of the orientation-preserving term (0: none)
    cycle_tolerance : τ of the confidence, relative to S's bounding-box diagonal
    anchors : anchors of the geodesic test, which become the landmarks once consistent

    Returns
    -------
    PointMap
    """
    from pyFM.functional import FunctionalMapping
    from pyFM.mesh import TriMesh

    t0 = time.perf_counter()
    SV, TV = np.asarray(SV, float), np.asarray(TV, float)
    dS, dT = decimate(SV, SF, vertices), decimate(TV, TF, vertices)
    k_max = int(min(k_max, len(dS[0]) - 2, len(dT[0]) - 2))
    k_init = int(min(k_init, k_max))
    with warnings.catch_warnings():   # pyFM warns on its defaults' deprecations
        warnings.simplefilter("ignore")
        fm = FunctionalMapping(TriMesh(*dS), TriMesh(*dT))
        fm.preprocess(n_descr=n_descr, descr_type="WKS", k_process=k_max, k_descr=k_max)
        fm.fit(K=(k_init, k_init), w_descr=1.0, w_lap=1e-2, w_dcomm=1e-1, w_orient=w_orient)
        C = fm.zoomout_refine(nit=max((k_max - k_init) // 5, 0), step=5)
    kT, kS = C.shape
    emb_S = np.asarray(fm.mesh1.eigenvectors[:, :kS]) @ C.T
    emb_T = np.asarray(fm.mesh2.eigenvectors[:, :kT])
    f = cKDTree(emb_T).query(emb_S)[1]   # decimated S → decimated T
    g = cKDTree(emb_S).query(emb_T)[1]   # decimated T → decimated S
    diag = float(np.linalg.norm(np.ptp(dS[0], axis=0)))
    e = np.linalg.norm(dS[0] - dS[0][g[f]], axis=1) / diag
    kept = orientation_kept(dS[0], dS[1], dT[0], dT[1], f)
    n_anchors = anchors
    anchors, iota = geodesic_consistency(dS, dT, f, n_anchors)
    conf = np.exp(-(e / cycle_tolerance) ** 2) * np.exp(-(iota / 0.1) ** 2)
    if kept < 0.5 or len(anchors) < 0.5 * min(n_anchors, len(dS[0])):   # a mirror image, or no consistent map
        conf, anchors = np.zeros(len(e)), anchors[:0]
    # full resolution: each vertex of S takes its nearest decimated vertex's match, whose target
    # is the vertex of T nearest to the decimated target vertex
    near = cKDTree(dS[0]).query(SV)[1]
    tv = cKDTree(TV).query(dT[0][f[near]])[1]
    lm = np.unique(cKDTree(SV).query(dS[0][anchors])[1])   # the anchors' vertices of S
    return PointMap(tv, TV[tv], e[near], conf[near], kept, time.perf_counter() - t0, lm, iota[near])


def farthest_points(V: np.ndarray, count: int) -> np.ndarray:
    """``count`` indices of V spread by farthest point sampling from vertex 0: ``(count,)``."""
    count = min(count, len(V))
    pick = np.zeros(count, np.int64)
    d = np.linalg.norm(V - V[0], axis=1)
    for j in range(1, count):   # one vectorized distance update per sample
        pick[j] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(V - V[pick[j]], axis=1))
    return pick


def geodesic_consistency(dS, dT, f, count: int, tol: float = 0.1) -> tuple[np.ndarray, np.ndarray]:
    """The kept anchors ``(L,)`` (decimated S vertices) and ι ``(n,)`` (module docstring)."""
    import potpourri3d as pp3d

    a = farthest_points(dS[0], count)
    solve_S = pp3d.MeshHeatMethodDistanceSolver(dS[0], dS[1])
    solve_T = pp3d.MeshHeatMethodDistanceSolver(dT[0], dT[1])
    # one heat-method solve per anchor (the factorizations are shared)
    DS = np.stack([solve_S.compute_distance(int(i)) for i in a])           # (L, n_S)
    DT = np.stack([solve_T.compute_distance(int(f[i])) for i in a])[:, f]  # (L, n_S) at f(i)
    D = float(DS[:, a].max())

    def disagree(X, Y):
        return np.abs(X - Y) > 0.2 * np.maximum(X, Y) + 0.02 * D

    pair = disagree(DS[:, a], DT[:, a])
    keep = np.ones(len(a), bool)
    while keep.sum() > 3:
        frac = pair[np.ix_(keep, keep)].mean(axis=1)
        if frac.max() < tol:
            break
        keep[np.flatnonzero(keep)[np.argmax(frac)]] = False
    return a[keep], disagree(DS[keep], DT[keep]).mean(axis=0)
