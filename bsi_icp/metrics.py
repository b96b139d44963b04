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


def singular_values(A: np.ndarray) -> np.ndarray:
    """Singular values, descending, of ``A (m, d, d)`` or ``(m, 3, 2)``: ``(m, k)``."""
    return np.linalg.svd(A, compute_uv=False)


def tet_distortion(A: np.ndarray, scale: float | None = None) -> dict[str, np.ndarray]:
    """Per-tet σmin, σmax, det, isometric/scaled/conformal distortion and flipped, ``(m,)`` each.

    Flipped tets (det ≤ 0) get infinite isometric and conformal distortion.
    """
    A = np.asarray(A, dtype=float)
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
    """(|Φ(M)| / |M|)^(1/3): the global scale of methods that have none of their own."""
    return float(np.cbrt(max(deformed_volume, 1e-300) / rest_volume))


def summarize(per: dict[str, np.ndarray], weights: np.ndarray) -> dict[str, float]:
    """Volume-weighted means and maxima of the per-element distortions, and the flip count.

    A mean over elements with infinite distortion (flips) is taken over the unflipped ones.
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


def triangle_jacobians(V0: np.ndarray, V1: np.ndarray, F: np.ndarray) -> np.ndarray:
    """3×2 Jacobians of the affine maps from rest triangles (in their own orthonormal frame)
    to deformed ones, ``(f, 3, 2)``."""
    P0, P1 = V0[F], V1[F]
    e1, e2 = P0[:, 1] - P0[:, 0], P0[:, 2] - P0[:, 0]
    x = e1 / np.linalg.norm(e1, axis=1, keepdims=True)
    nrm = np.cross(e1, e2)
    y = np.cross(nrm / np.linalg.norm(nrm, axis=1, keepdims=True), x)
    D = np.stack([np.stack([np.sum(e1 * x, 1), np.sum(e1 * y, 1)], 1),
                  np.stack([np.sum(e2 * x, 1), np.sum(e2 * y, 1)], 1)], axis=2)  # (f, 2, 2) columns
    E = np.stack([P1[:, 1] - P1[:, 0], P1[:, 2] - P1[:, 0]], axis=2)  # (f, 3, 2)
    return E @ np.linalg.inv(D)


def triangle_flips(V0: np.ndarray, V1: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Normal reversals ``(f,)`` bool: the deformed normal n1 of a triangle against its rest
    normal n0, flipped when n0·n1 ≤ 0 (the flip count of :func:`triangle_distortion`, without
    its Jacobians and singular values)."""
    n0 = np.cross(V0[F[:, 1]] - V0[F[:, 0]], V0[F[:, 2]] - V0[F[:, 0]])
    n1 = np.cross(V1[F[:, 1]] - V1[F[:, 0]], V1[F[:, 2]] - V1[F[:, 0]])
    return np.sum(n0 * n1, axis=1) <= 0


def triangle_distortion(V0: np.ndarray, V1: np.ndarray, F: np.ndarray, scale: float | None = None) -> dict:
    """Per-triangle distortions as :func:`tet_distortion` in 2D; flipped = normal reversal
    relative to the rest normal (dot product ≤ 0, :func:`triangle_flips`)."""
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
    return float(np.linalg.norm(np.ptp(np.asarray(V, dtype=float), axis=0)))


def ground_truth_error(deformed: np.ndarray, target: np.ndarray) -> dict[str, float]:
    """|Φ(s_i) − t_i| over the target's bbox diagonal: mean, median, p95, max."""
    d = np.linalg.norm(np.asarray(deformed) - np.asarray(target), axis=1) / bbox_diagonal(target)
    return {"gt_mean": float(d.mean()), "gt_median": float(np.median(d)),
            "gt_p95": float(np.percentile(d, 95)), "gt_max": float(d.max())}
