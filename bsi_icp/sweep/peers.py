"""Peer methods for comparisons: surface registrations without a cage, scored by the same
metrics as ours (on triangles, docs/metrics.md).

- ``nricp_amberg``, ``nricp_sumner``: trimesh.registration (optional dependency ``trimesh``);
  landmarks of the pair, when given, become trimesh's ``source_landmarks`` / ``target_positions``.
- ``cpd``: pycpd.DeformableRegistration (optional dependency ``pycpd``). CPD is O(M·N) in
  memory, so it runs on ``n_points`` subsampled vertices of each mesh (default 2000), in
  coordinates normalized by the target's centroid and RMS radius; the fitted field
  v(y) = Σ_i g(y, y_i) w_i, g = exp(-|y - y_i|² / 2β²), is then evaluated at every source vertex.

Every function has the signature of :mod:`bsi_icp.sweep.methods` runs and returns a MethodOutput.
"""

from __future__ import annotations

import time

import numpy as np

from bsi_icp.sweep.methods import MethodOutput, surface_output
from bsi_icp.sweep.surface import read_surface


def read_landmarks(path, S: np.ndarray, T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Landmark pairs as trimesh wants them: source vertex indices ``(k,)`` and target positions
    ``(k, 3)``, read by :func:`bsi_icp.registration.correspondences.load_landmarks` (both its
    line forms, file:line errors)."""
    from bsi_icp.registration.correspondences import load_landmarks

    lm = load_landmarks(path, len(S), T)
    return lm.source, lm.target


def _kwargs(params: dict, keys) -> dict:
    return {k: params[k] for k in keys if params.get(k) is not None}


def _nricp(fn_name: str, keys, source, target, params, ground_truth, landmarks) -> MethodOutput:
    import trimesh
    import trimesh.registration as reg

    S, F = read_surface(source)
    T, G = read_surface(target)
    kw = _kwargs(params, keys)
    if kw.get("steps") is not None:
        kw["steps"] = [list(s) for s in kw["steps"]]
    if landmarks:
        si, tp = read_landmarks(landmarks, S, T)
        kw["source_landmarks"] = si
        kw["target_positions"] = tp
    t0 = time.perf_counter()
    D = getattr(reg, fn_name)(trimesh.Trimesh(S, F, process=False), trimesh.Trimesh(T, G, process=False), **kw)
    D = np.asarray(D, dtype=np.float64)
    return surface_output(source, S, F, D, T, G, ground_truth, {"solve": time.perf_counter() - t0})


def run_nricp_amberg(source, target, params, ground_truth=None, landmarks=None, seed=0) -> MethodOutput:
    keys = ("steps", "eps", "gamma", "distance_threshold", "use_faces", "use_vertex_normals", "neighbors_count")
    return _nricp("nricp_amberg", keys, source, target, params, ground_truth, landmarks)


def run_nricp_sumner(source, target, params, ground_truth=None, landmarks=None, seed=0) -> MethodOutput:
    keys = ("steps", "distance_threshold", "use_faces", "use_vertex_normals", "neighbors_count", "face_pairs_type")
    return _nricp("nricp_sumner", keys, source, target, params, ground_truth, landmarks)


def gaussian_field(Y: np.ndarray, Yc: np.ndarray, W: np.ndarray, beta: float, chunk: int = 4096) -> np.ndarray:
    """Displacements ``(n,3)`` at ``Y (n,3)`` of the CPD field with centres ``Yc (m,3)`` and
    coefficients ``W (m,3)``: Σ_i exp(-|y - c_i|² / 2β²) w_i, in chunks of rows to bound memory."""
    out = np.empty_like(Y)
    for a in range(0, len(Y), chunk):
        d2 = np.sum((Y[a:a + chunk, None, :] - Yc[None]) ** 2, axis=2)
        out[a:a + chunk] = np.exp(-d2 / (2 * beta * beta)) @ W
    return out


def run_cpd(source, target, params, ground_truth=None, landmarks=None, seed=0) -> MethodOutput:
    from pycpd import DeformableRegistration

    S, F = read_surface(source)
    T, G = read_surface(target)
    rng = np.random.default_rng(seed)
    n = params.get("n_points") or 2000
    si = rng.choice(len(S), min(n, len(S)), replace=False)
    ti = rng.choice(len(T), min(n, len(T)), replace=False)
    c = T.mean(axis=0)
    r = float(np.sqrt(np.mean(np.sum((T - c) ** 2, axis=1))))
    Sn, Tn = (S - c) / r, (T - c) / r
    kw = _kwargs(params, ("alpha", "beta", "max_iterations", "tolerance", "w"))
    t0 = time.perf_counter()
    reg = DeformableRegistration(X=Tn[ti], Y=Sn[si], **kw)
    reg.register()
    _, W = reg.get_registration_parameters()
    D = (Sn + gaussian_field(Sn, Sn[si], W, reg.beta)) * r + c
    return surface_output(source, S, F, D, T, G, ground_truth, {"solve": time.perf_counter() - t0})
