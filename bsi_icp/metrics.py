"""Metrics shared by every method, ours and peers (definitions: docs/metrics.md).

Per tet j with singular values σ1 ≥ σ2 ≥ σ3 of A_j:
    isometric distortion          max(σ1, 1/σ3)
    scaled isometric distortion   max(σ1/s, s/σ3), s the method's global scale
                                  (bsi: its optimized s; others (|Φ(M)|/|M|)^(1/3))
    conformal distortion          σ1/σ3
    flipped                       det A_j ≤ 0
reported as volume-weighted mean and max. Triangles of surface methods use the two singular
values of their 3×2 Jacobian and surface flips (normal reversal).
Fit: symmetric RMS of closest-point distances between Φ(S) and T over T's bbox diagonal.
Ground truth: |Φ(s_i) − t_i| over T's bbox diagonal: mean, median, p95, max.
"""

from __future__ import annotations

import numpy as np

# the Parameters entries of every function of a surface map V0 -> V1 on triangles F
_SURFACE_MAP = """V0, V1 : ndarray, shape (n, 3)
        Rest and deformed vertices.
    F : ndarray, shape (f, 3)
        Triangles."""


def _surface_map_doc(func):
    """Fill ``{surface_map}`` in ``func``'s docstring with the shared Parameters entries."""
    if func.__doc__:  # None under python -OO
        func.__doc__ = func.__doc__.replace("{surface_map}", _SURFACE_MAP)
    return func


def singular_values(A: np.ndarray) -> np.ndarray:
    """Singular values σ_1 ≥ … ≥ σ_k of each Jacobian.

    Parameters
    ----------
    A : ndarray, shape (m, d, d) or (m, 3, 2)
        Per-element Jacobians.

    Returns
    -------
    ndarray, shape (m, k)
        Descending singular values, k = min of the last two dimensions.
    """
    return np.linalg.svd(A, compute_uv=False)


def tet_distortion(A: np.ndarray, scale: float | None = None, compiled: bool = False) -> dict[str, np.ndarray]:
    """Per-tet distortions of the Jacobians A_j with singular values σ1 ≥ σ2 ≥ σ3.

    isometric max(σ1, 1/σ3), scaled isometric max(σ1/s, s/σ3), conformal σ1/σ3, flipped
    det A_j ≤ 0; a flipped tet gets infinite distortions (docs/metrics.md).

    Parameters
    ----------
    A : ndarray, shape (m, 3, 3)
        Jacobians, rest to deformed.
    scale : float, optional
        The global scale s of the scaled isometric distortion (None: 1).
    compiled : bool
        σ1 and σ3 from the eigenvalues of AᵀA (:func:`~bsi_icp.sv.measures.extreme_singular_values`,
        accurate to about 1e-16·σ1²/σ3) instead of LAPACK's SVD: for the ICP history's
        per-iteration figures; what is written and certified is measured by the SVD.

    Returns
    -------
    dict of str to ndarray, each shape (m,)
        ``sigma_min`` σ3, ``sigma_max`` σ1, ``det``, ``isometric``, ``scaled_isometric``,
        ``conformal`` (float) and ``flipped`` (int8, 1 where det ≤ 0).
    """
    A = np.asarray(A, dtype=float)
    if compiled:
        from .sv.measures import extreme_singular_values

        smax, smin = extreme_singular_values(A)
    else:
        sig = singular_values(A)
        smax, smin = sig[:, 0], sig[:, -1]
    det = np.linalg.det(A)
    flipped = det <= 0
    with np.errstate(divide="ignore"):
        inv = np.where(smin > 0, 1.0 / np.where(smin > 0, smin, 1.0), np.inf)
        iso = np.maximum(smax, inv)
        conf = np.where(smin > 0, smax / np.where(smin > 0, smin, 1.0), np.inf)
        if scale is None:
            scale = 1.0
        siso = np.maximum(smax / scale, scale * inv)
    iso = np.where(flipped, np.inf, iso)
    conf = np.where(flipped, np.inf, conf)
    siso = np.where(flipped, np.inf, siso)
    return {"sigma_min": smin, "sigma_max": smax, "det": det, "isometric": iso,
            "scaled_isometric": siso, "conformal": conf, "flipped": flipped.astype(np.int8)}


def volume_scale(rest_volume: float, deformed_volume: float) -> float:
    """The global scale s = (|Φ(M)| / |M|)^(1/3) of methods that have none of their own.

    Parameters
    ----------
    rest_volume : float
        |M|, the rest volume.
    deformed_volume : float
        |Φ(M)| = Σ_j |t_j| det A_j (floored at 1e-300).

    Returns
    -------
    float
        s.
    """
    return float(np.cbrt(max(deformed_volume, 1e-300) / rest_volume))


def summarize(per: dict[str, np.ndarray], weights: np.ndarray) -> dict[str, float]:
    """Weighted means and maxima of the per-element distortions, and the flip count.

    For d ∈ {isometric, scaled_isometric, conformal}: ``d_max`` = max_j d_j over all elements and
    ``d_mean`` = Σ w_j d_j / Σ w_j over the unflipped ones (docs/metrics.md, "Summaries").

    Parameters
    ----------
    per : dict of str to ndarray, each shape (m,)
        The output of :func:`tet_distortion` or :func:`triangle_distortion`.
    weights : ndarray, shape (m,)
        Element weights (normalized rest volumes or areas).

    Returns
    -------
    dict of str to float
        ``isometric_max``, ``isometric_mean``, ``scaled_isometric_max``/``_mean``,
        ``conformal_max``/``_mean``, ``sigma_min``, ``sigma_max``, ``min_det`` and ``flipped``
        (int, the count).
    """
    w = np.asarray(weights, dtype=float)
    out = {}
    ok = per["flipped"] == 0
    for key in ("isometric", "scaled_isometric", "conformal"):
        v = per[key]
        out[f"{key}_max"] = float(np.max(v))
        ww = w[ok]
        out[f"{key}_mean"] = float(np.sum(ww * v[ok]) / np.sum(ww)) if ok.any() else float("inf")
    out["sigma_min"] = float(np.min(per["sigma_min"]))
    out["sigma_max"] = float(np.max(per["sigma_max"]))
    out["min_det"] = float(np.min(per["det"]))
    out["flipped"] = int(np.sum(per["flipped"]))
    return out


@_surface_map_doc
def triangle_jacobians(V0: np.ndarray, V1: np.ndarray, F: np.ndarray) -> np.ndarray:
    """3×2 Jacobians of the affine maps from rest triangles to deformed ones.

    Each rest triangle is expressed in its own orthonormal frame (e1 along its first edge,
    e2 = n × e1); with D (2×2) its edges in that frame and E (3×2) the deformed edges,
    A_f = E D⁻¹.

    Parameters
    ----------
    {surface_map}

    Returns
    -------
    ndarray, shape (f, 3, 2)
        The Jacobians A_f.
    """
    P0, P1 = V0[F], V1[F]
    e1, e2 = P0[:, 1] - P0[:, 0], P0[:, 2] - P0[:, 0]
    x = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    nrm = np.cross(e1, e2)
    y = np.cross(nrm / np.linalg.norm(nrm, axis=1, keepdims=True), x)
    D = np.stack([np.stack([np.sum(e1 * x, 1), np.sum(e1 * y, 1)], 1),
                  np.stack([np.sum(e2 * x, 1), np.sum(e2 * y, 1)], 1)], axis=2)  # (f, 2, 2) columns
    E = np.stack([P1[:, 1] - P1[:, 0], P1[:, 2] - P1[:, 0]], axis=2)  # (f, 3, 2)
    return E @ np.linalg.inv(D)


@_surface_map_doc
def triangle_flips(V0: np.ndarray, V1: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Normal reversals: a triangle is flipped when n0 · n1 ≤ 0, n = (v1 − v0) × (v2 − v0) at
    rest (n0) and deformed (n1); the flip count of :func:`triangle_distortion` without its
    Jacobians and singular values.

    Parameters
    ----------
    {surface_map}

    Returns
    -------
    ndarray of bool, shape (f,)
        True where the normal reversed.
    """
    return np.sum(triangle_cross(V0, F) * triangle_cross(V1, F), axis=1) <= 0


@_surface_map_doc
def triangle_distortion(V0: np.ndarray, V1: np.ndarray, F: np.ndarray, scale: float | None = None) -> dict:
    """Per-triangle distortions as :func:`tet_distortion`, in 2D: from the two singular values
    σ1 ≥ σ2 of each 3×2 Jacobian (:func:`triangle_jacobians`); flipped = normal reversal
    (:func:`triangle_flips`), with infinite distortions.

    Parameters
    ----------
    {surface_map}
    scale : float, optional
        The global scale s (None: 1).

    Returns
    -------
    dict of str to ndarray, each shape (f,)
        The keys of :func:`tet_distortion`; ``det`` is σ1σ2, or −1 for a flipped triangle.
    """
    A = triangle_jacobians(V0, V1, F)
    sig = singular_values(A)
    smax, smin = sig[:, 0], sig[:, 1]
    flipped = triangle_flips(V0, V1, F)
    s = 1.0 if scale is None else scale
    with np.errstate(divide="ignore", invalid="ignore"):
        inv = np.where(smin > 0, 1.0 / np.maximum(smin, 1e-300), np.inf)
        iso = np.where(flipped, np.inf, np.maximum(smax, inv))
        conf = np.where(flipped, np.inf, smax * inv)
        siso = np.where(flipped, np.inf, np.maximum(smax / s, s * inv))
    return {"sigma_min": smin, "sigma_max": smax, "det": np.where(flipped, -1.0, smax * smin),
            "isometric": iso, "scaled_isometric": siso, "conformal": conf,
            "flipped": flipped.astype(np.int8)}


def bbox_diagonal(V: np.ndarray) -> float:
    """Length ‖max_i v_i − min_i v_i‖ of the diagonal of the axis-aligned bounding box.

    Parameters
    ----------
    V : ndarray, shape (n, 3)
        Points.

    Returns
    -------
    float
        The diagonal's length, the unit of every fit and ground-truth error.
    """
    return float(np.linalg.norm(np.ptp(np.asarray(V, dtype=float), axis=0)))


def ground_truth_error(deformed: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """Ground-truth error e_i = |Φ(s_i) − t_i| / diag(T) of corresponding points.

    Parameters
    ----------
    deformed : ndarray, shape (n, 3)
        The deformed source points Φ(s_i).
    target : ndarray, shape (n, 3)
        Their true positions t_i (the diagonal is taken over these).

    Returns
    -------
    dict of str to float
        ``gt_mean``, ``gt_median``, ``gt_p95`` (95th percentile) and ``gt_max`` of e.
    """
    d = np.linalg.norm(np.asarray(deformed) - np.asarray(target), axis=1) / bbox_diagonal(target)
    return {"gt_mean": float(d.mean()), "gt_median": float(np.median(d)),
            "gt_p95": float(np.percentile(d, 95)), "gt_max": float(d.max())}


def triangle_cross(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """(v1 − v0) × (v2 − v0) of each triangle, twice its area times its unit normal.

    Parameters
    ----------
    V : ndarray, shape (n, 3)
        Vertices.
    F : ndarray, shape (f, 3)
        Triangles.

    Returns
    -------
    ndarray, shape (f, 3)
        The cross products.
    """
    return np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])


def triangle_areas(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Triangle areas ½‖(v1 − v0) × (v2 − v0)‖.

    Parameters
    ----------
    V : ndarray, shape (n, 3)
        Vertices.
    F : ndarray, shape (f, 3)
        Triangles.

    Returns
    -------
    ndarray, shape (f,)
        The areas.
    """
    return 0.5 * np.linalg.norm(triangle_cross(V, F), axis=1)
