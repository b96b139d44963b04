"""``register(source, target, config)``: the whole pipeline of paper §6.2 in one call.

load + validate → align (similarity) → cage around the aligned source, Φ(S) = W U → HKS on
S and T → ICP loop (bsi-ICP or baseline) → metrics measured on the output → result.
"""

from __future__ import annotations

import time
import warnings
from pathlib import Path
from typing import Callable

import numpy as np
import scipy.sparse as sp

from .. import metrics
from ..errors import ConfigError, InputError, MeshError
from ..mesh.tetmesh import TetMesh
from .config import RegistrationConfig
from .estimation import estimation
from .guarantee import bound_of, certify, surface_measures
from .icp import run_icp
from .result import RegistrationResult


def _as_config(config) -> RegistrationConfig:
    if config is None:
        return RegistrationConfig()
    if isinstance(config, RegistrationConfig):
        return config
    if isinstance(config, dict):
        from pydantic import ValidationError

        try:
            return RegistrationConfig.model_validate(config)
        except ValidationError as exc:
            err = exc.errors()[0]
            raise ConfigError(f"config field {'.'.join(map(str, err['loc']))}: {err['msg']}") from None
    raise ConfigError(f"config must be a dict or RegistrationConfig, got {type(config).__name__}")


def _surface(x, role: str):
    from ..mesh.io import Surface, load_surface

    if isinstance(x, Surface):
        return x
    if isinstance(x, (str, Path)):
        return load_surface(x, allow_point_cloud=(role == "target"))
    if isinstance(x, tuple) and len(x) == 2:
        V, F = (np.asarray(a) for a in x)
        return Surface(V=V.astype(float), F=F.astype(np.int64), path=Path(f"<{role}>"))
    raise InputError(f"{role}: expected a path, a Surface or a (V, F) tuple, got {type(x).__name__}")


def _build_cage(SV: np.ndarray, SF: np.ndarray, cfg: RegistrationConfig):
    """(CV, CT, kind) for ``cfg.cage``. "auto" takes the solid cage for a watertight source
    (an articulated body: grid cells inside the body or holding a vertex, so limbs move apart
    and every vertex is in a tet) and the enclosing one for an open surface."""
    from ..mesh import cage as cage_mod
    from ..mesh.solid_cage import solid_cage

    kind = cfg.cage
    if kind == "auto":
        kind = "solid" if cage_mod.boundary_edges(SF) == 0 else "enclosing"
    try:
        if kind == "solid":
            return (*solid_cage(SV, SF, target_tets=cfg.cage_tets), kind)
        if kind == "interior":
            CV, CT = cage_mod.interior_cage(SV, SF, target_tets=cfg.cage_tets, method=cfg.cage_method or "tetwild")
            return CV, CT, kind
    except MeshError as exc:
        if cfg.cage != "auto":
            raise
        warnings.warn(f"{kind} cage failed ({exc}); using the enclosing cage")
    CV, CT = cage_mod.enclosing_cage(SV, SF, target_tets=cfg.cage_tets, margin=cfg.cage_margin, seed=cfg.seed,
                                     method=cfg.cage_method or "voxel")
    return CV, CT, "enclosing"


def _embed(CV: np.ndarray, CT: np.ndarray, SV: np.ndarray, cfg: RegistrationConfig, kind: str):
    """``W`` with ``W @ CV == SV``: barycentric rows; vertices outside the cage get moving
    least squares rows only when ``cfg.extrapolate`` (no bound holds for them), else MeshError."""
    from ..mesh import embedding

    tet, bary = embedding.locate(CV, CT, SV)
    out = int((tet < 0).sum())
    if out and not cfg.extrapolate:
        raise MeshError(f"{out} of {len(SV)} source vertices lie outside the {kind} cage, where no bound "
                        f"holds; use cage: solid (the default for a watertight source) or enclosing, or "
                        f"set extrapolate: true to embed them by moving least squares (reported as uncovered)")
    if out:
        return embedding.embed(CV, CT, SV)
    rows = np.repeat(np.arange(len(SV)), 4)
    return sp.csr_matrix((bary.ravel(), (rows, CT[tet].ravel())), shape=(len(SV), len(CV)))


def _apply(M: np.ndarray, V: np.ndarray) -> np.ndarray:
    return V @ M[:3, :3].T + M[:3, 3]


def register(source, target, config=None, ground_truth=None, seed: int | None = None,
             progress: bool | Callable[[dict], None] = False, keep_on_interrupt: bool = False) -> RegistrationResult:
    """Register ``source`` S onto ``target`` T by a cage map Φ (paper §6.2).

    After a similarity alignment, the source's surface points are Φ(S) = W U with U the
    deformed cage vertices. Each ICP iteration n matches Φ(S) and T both ways and takes a step:

    - bsi: minimize λ_f f_fit(U) + λ_s aaap(U) subject to max(σ1/s, s/σ3) ≤ k⁽ⁿ⁾ on every cage
      tet, k⁽ⁿ⁾ = 1 + nΔ up to ``k_max``;
    - baseline: minimize λ_f f_fit + λ_s aaap + λ_r⁽ⁿ⁾ arap with λ_r decaying by δ_r.

    Parameters
    ----------
    source : str, Path, Surface or tuple
        The source triangle mesh: a file, a loaded :class:`~bsi_icp.mesh.io.Surface`, or
        ``(V (n, 3), F (f, 3))``.
    target : str, Path, Surface or tuple
        The target: a triangle mesh or a point cloud, in the same forms (``F`` may be empty).
    config : dict or RegistrationConfig, optional
        The parameters (docs/registration.md, "Parameters"); None takes the defaults.
    ground_truth : None, 'same-connectivity', str or Path
        ``'same-connectivity'``: vertex i of S corresponds to vertex i of T; a path: a surface
        with one point per source vertex, in the target's frame; None: no ground-truth error.
    seed : int, optional
        Overrides ``config.seed``.
    progress : bool or callable
        True: a tqdm bar; a callable: called with each ICP iteration's history entry.
    keep_on_interrupt : bool
        A Ctrl-C during the ICP loop, after its first iteration, returns the result of the
        last completed iteration, measured and certified like a finished one, with
        ``metrics['interrupted_at']`` the iteration it stopped; otherwise the
        KeyboardInterrupt propagates.

    Returns
    -------
    RegistrationResult
        ``deformed_V (n, 3)`` (the source's connectivity, in the target's frame), the rest and
        deformed cage ``cage_V, cage_U (n_c, 3)`` with ``cage_T (m, 4)``, ``alignment (4, 4)``,
        ``metrics`` measured on the output (docs/metrics.md), ``history``, ``timings`` and
        ``per_tet`` arrays ``(m,)``; ``save(folder)`` writes the outputs.

    Raises
    ------
    InputError, MeshError, ConfigError
        Bad inputs or configuration, with a one-line message naming the file or field.
    """
    from ..mesh import hks as hks_mod
    from . import align as align_mod, correspondences as corr_mod

    cfg = _as_config(config)
    if seed is not None:
        cfg = cfg.model_copy(update={"seed": int(seed)})
    t_all = time.perf_counter()
    timings = {}
    S = _surface(source, "source")
    T = _surface(target, "target")
    if S.is_point_cloud or len(S.F) == 0:
        raise InputError(f"{S.path}: the source must be a triangle mesh (the target may be a point cloud)")
    gt = _ground_truth(ground_truth, S, T)

    t0 = time.perf_counter()
    al = align_mod.align(S.V, S.F, T.V, T.F, method=cfg.align, seed=cfg.seed)
    SV = _apply(al.matrix, S.V)
    timings["align"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    if cfg.cage_file:
        from ..mesh.io import load_tetmesh

        CV, CT = load_tetmesh(cfg.cage_file)  # in the source's frame: aligned like the source
        CV = _apply(al.matrix, CV)
        cage_kind = "file"
    else:
        CV, CT, cage_kind = _build_cage(SV, S.F, cfg)
    cage = TetMesh(CV, CT)
    W = _embed(cage.V, cage.T, SV, cfg, cage_kind)
    timings["cage"] = time.perf_counter() - t0

    t0 = time.perf_counter()
    # one common time grid, so that the two signatures are comparable
    hS, hT = hks_mod.hks_pair(SV, S.F, T.V, T.F if len(T.F) else None, n_times=cfg.hks_times, k=cfg.hks_eigenpairs)
    timings["hks"] = time.perf_counter() - t0

    scene = corr_mod.target_index(T.V, T.F if len(T.F) else None)
    TF = T.F if len(T.F) else None
    lm = corr_mod.load_landmarks(cfg.landmarks, len(S.V), T.V) if cfg.landmarks else None
    opts = corr_mod.CorrespondenceOptions(
        hks_weights=cfg.hks_weights, reject_distance=cfg.reject_distance, max_angle=cfg.reject_angle,
        normalize=True, landmarks=lm, landmark_weight=cfg.landmark_weight / max(len(lm), 1) if lm else 0.0,
        landmark_decay=cfg.landmark_decay)
    diag = metrics.bbox_diagonal(T.V)

    def match(surf: np.ndarray, n: int):
        # f_fit is a mean over each direction's pairs, in units of the target's diagonal
        corr = corr_mod.correspondences(surf, S.F, T.V, TF, scene, hS, hT, opts, iteration=n)
        return corr.quadratic(W) * (1.0 / diag ** 2), corr.stats, corr

    bar = _progress(progress, cfg)
    state = run_icp(cage, W, match, cfg, progress=bar, surface_faces=S.F, rest_surface=SV,
                    keep_on_interrupt=keep_on_interrupt)
    if hasattr(bar, "close"):
        bar.close()
    timings["matching"] = state.timings["matching"]
    timings["solve"] = state.timings["solve"]

    deformed = W @ state.U
    est = estimation(cfg.method)
    scale = est.distortion_scale(state.scale)
    A = cage.jacobians(state.U)
    vol_scale = metrics.volume_scale(1.0, float(np.sum(np.linalg.det(A) * cage.volumes)))
    per = metrics.tet_distortion(A, scale if scale is not None else vol_scale)
    summary = metrics.summarize(per, cage.volumes)
    cert = certify(cage.V, cage.T, state.U, bound_of(cfg, state), SV, deformed, S.F,
                   require_coverage=not cfg.extrapolate, solver_certified=state.solver_certified)
    summary.update(surface_measures(cert))
    summary["solver_certified"] = state.solver_certified
    plain = corr_mod.CorrespondenceOptions(hks_weights=False, reject_distance=None, max_angle=None)
    final = corr_mod.correspondences(deformed, S.F, T.V, TF, scene, options=plain)
    summary["fit_rms"] = float(final.stats["rms_distance"]) / diag
    from .vertex_maps import vertex_maps

    per_vertex = vertex_maps(SV, deformed, cage.V, cage.T, per["scaled_isometric"], scene)
    summary["fit_energy"] = float(state.history[-1]["fit_energy"]) if state.history else float("nan")
    summary["scale"] = float(scale if scale is not None else vol_scale)
    summary.update(est.final(state.stage))
    summary["iterations"] = len(state.history)
    summary["interrupted_at"] = state.interrupted
    summary["cage_tets"] = int(cage.m)
    summary["cage_kind"] = cage_kind
    summary["certificate"] = state.certificate
    if gt is not None:
        summary.update(metrics.ground_truth_error(deformed, gt))
        summary["gt_initial_mean"] = metrics.ground_truth_error(S.V if cfg.align == "none" else SV, gt)["gt_mean"]
    timings["total"] = time.perf_counter() - t_all
    per_tet = {k: per[k] for k in ("sigma_min", "sigma_max", "det", "isometric", "scaled_isometric",
                                    "conformal", "flipped")}
    last = state.last_match
    corr_arrays = {k: getattr(last, k) for k in ("fwd_src", "fwd_pts", "fwd_w", "bwd_tgt", "bwd_pts",
                                                 "bwd_corners", "bwd_bary", "bwd_w", "lm_src", "lm_pts", "lm_w")} \
        if last is not None else {}
    return RegistrationResult(
        method=cfg.method, source_V=S.V, source_F=S.F, target_V=T.V, target_F=T.F, deformed_V=deformed,
        cage_V=cage.V, cage_U=state.U, cage_T=cage.T, alignment=al.matrix, scale=summary["scale"],
        metrics=summary, history=state.history, timings=timings,
        config=cfg.model_dump(mode="json"), per_tet=per_tet, per_vertex=per_vertex, correspondences=corr_arrays,
        source_path=S.path if isinstance(source, (str, Path)) else None,
        target_path=T.path if isinstance(target, (str, Path)) else None)


def _ground_truth(spec, S, T):
    if spec is None:
        return None
    if spec == "same-connectivity":
        if len(S.V) != len(T.V):
            raise InputError(f"ground truth by shared connectivity needs equal vertex counts: "
                             f"{S.path} has {len(S.V)}, {T.path} has {len(T.V)}")
        return T.V
    from ..mesh.io import load_surface

    G = load_surface(spec, allow_point_cloud=True)
    if len(G.V) != len(S.V):
        raise InputError(f"{spec}: ground truth needs one point per source vertex ({len(S.V)}), has {len(G.V)}")
    return G.V


def _progress(progress, cfg):
    if callable(progress):
        return progress
    if not progress:
        return None
    from tqdm import tqdm

    bar = tqdm(total=cfg.iterations, desc=cfg.method, unit="it", leave=True)

    def cb(e):
        post = {"fit": f"{e['fit_energy']:.3g}", "maxdist": f"{e['max_scaled_isometric']:.3g}", "flips": e["flipped"]}
        if "k" in e:
            post = {"k": f"{e['k']:.3g}", **post}
        else:
            post = {"lam_r": f"{e['lambda_r']:.3g}", **post}
        bar.set_postfix(post)
        bar.update(1)

    cb.close = bar.close
    return cb
