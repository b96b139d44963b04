"""Surface meshes as the sweep needs them: read/write triangle meshes and score a deformed
surface with the shared metrics of :mod:`bsi_icp.metrics` (docs/metrics.md), for methods
that have no cage (peers, the stand-in method).

Surface scoring, for rest vertices ``S (n,3)``, faces ``F (f,3)``, deformed ``D (n,3)``
and target ``T (p,3), G (g,3)``:
    per-triangle distortion of the 3×2 Jacobians, with the global scale
    s = (area(D) / area(S))^(1/2); area-weighted means and maxima; flips = triangles whose
    normal reversed;
    fit_rms = sqrt(mean(d²)) over the closest-point distances of D's vertices to T and of T's
    vertices to D (both point-to-triangle), divided by T's bounding-box diagonal;
    ground truth (same connectivity): :func:`bsi_icp.metrics.ground_truth_error`.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from bsi_icp import metrics as M
from bsi_icp.mesh import folds, intersections
from bsi_icp.mesh.closest import SurfaceIndex
from bsi_icp.errors import MeshError


def read_surface(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Triangle mesh at ``path``: ``V (n,3) float64, F (f,3) int64``, read and validated by
    :func:`bsi_icp.mesh.io.load_surface` without repair, so the vertex order is the file's
    (ground truth by shared connectivity relies on it)."""
    from bsi_icp.mesh.io import load_surface

    surf = load_surface(path, allow_point_cloud=False, repair=False)
    return surf.V, surf.F


def write_surface(path: str | Path, V: np.ndarray, F: np.ndarray) -> None:
    """Write ``V, F`` to ``path`` (format from the suffix, atomic): :func:`bsi_icp.mesh.io.save_surface`."""
    from bsi_icp.mesh.io import save_surface

    save_surface(path, np.asarray(V, float), np.asarray(F))


def same_connectivity(a: str | Path, b: str | Path) -> bool:
    """Whether two surface files have the same vertex count and identical face arrays."""
    Va, Fa = read_surface(a)
    Vb, Fb = read_surface(b)
    return Va.shape == Vb.shape and Fa.shape == Fb.shape and bool(np.array_equal(Fa, Fb))


def closest_distances(P: np.ndarray, V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Distance ``(k,)`` from each point of ``P (k,3)`` to the surface ``(V, F)``: exact
    point-to-triangle, in float64 (mesh.closest, the registration's own index)."""
    return SurfaceIndex(np.asarray(V, float), np.asarray(F)).query(np.asarray(P, float)).dist


def fit_rms(D: np.ndarray, F: np.ndarray, T: np.ndarray, G: np.ndarray) -> float:
    """Symmetric RMS closest-point distance between ``(D, F)`` and ``(T, G)`` over diag(T)."""
    d1 = closest_distances(D, T, G)
    d2 = closest_distances(T, D, F)
    d = np.concatenate([d1, d2])
    return float(np.sqrt(np.mean(d * d)) / M.bbox_diagonal(T))


def surface_scores(S: np.ndarray, F: np.ndarray, D: np.ndarray, T: np.ndarray, G: np.ndarray,
                   ground_truth: bool = False) -> tuple[dict, dict]:
    """Metrics dict (flat floats/ints) and per-triangle arrays for a deformed surface ``D``.

    Keys follow the registration result: isometric_mean/max, scaled_isometric_mean/max,
    conformal_mean/max, flipped (= surface_normals_reversed, triangles), surface_folds,
    self_intersections_new, fit_rms, scale, gt_* when
    ``ground_truth`` (requires ``T`` to share ``S``'s vertex order).
    """
    a0, a1 = M.triangle_areas(S, F), M.triangle_areas(D, F)
    scale = float(np.sqrt(max(a1.sum(), 1e-300) / a0.sum()))
    per = M.triangle_distortion(S, D, F, scale=scale)
    out = M.summarize(per, a0 / a0.sum())
    # the triangles' flips are normal reversals (rotation); folds and self-intersections are
    # the surface measures every method gets (certificate module docstring)
    out["surface_normals_reversed"] = out["flipped"]
    out["surface_folds"] = folds.surface_folds(S, D, F)
    out["self_intersections_new"] = intersections.self_intersections_new(S, D, F)
    out["scale"] = scale
    out["fit_rms"] = fit_rms(D, F, T, G)
    if ground_truth:
        if T.shape != D.shape:
            raise MeshError(f"ground truth needs the same vertex count: source {D.shape[0]}, target {T.shape[0]}")
        out.update(M.ground_truth_error(D, T))
    return out, per
