"""``register(source, target, config)``: the whole pipeline of paper §6.2 in one call.

load + validate → align (similarity) → cage around the aligned source, Φ(S) = W U → HKS on
S and T → ICP loop (bsi-ICP or baseline) → metrics measured on the output → result.

The computation runs on the repaired surfaces (``Surface.V, F``); the output is the source as
its file stores it (``Surface.file``): every file vertex is embedded in the cage (the rows of
W at the repaired vertex it coincides with, else its own barycentric or MLS row) and moved by
the cage map, so the deformed source has the file's vertices, in order, and its faces.
Landmark and ground-truth indices are file indices.

Unit free: the computation runs on x̂ = (x − c)/d (rounded to multiples of 2⁻³⁰, see
``_unit``) with c the centre and d the diagonal of the bounding box of source and target
together, so no tolerance depends on the coordinates' unit or offset; the outputs (deformed source, cages, alignment, correspondence points) are mapped
back by x = d x̂ + c, and the metrics are relative (distances over the target's diagonal).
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
from .estimation import estimation, schedule_end
from .guarantee import bound_of, certify, surface_measures
from .icp import ICPState, refined_warm, repair_folds, run_icp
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


def _cage_kind(SF: np.ndarray, cfg: RegistrationConfig) -> str:
    """``cfg.cage`` with "auto" resolved: the solid cage for a closed source, or one with only
    small holes (an articulated body: grid cells inside the body or holding a vertex, so limbs
    move apart and every vertex is in a tet), the enclosing one for an open surface."""
    from ..mesh.holes import almost_closed

    if cfg.cage != "auto":
        return cfg.cage
    return "solid" if almost_closed(SF) else "enclosing"


def _build_cage(SV: np.ndarray, SF: np.ndarray, cfg: RegistrationConfig, kind: str | None = None):
    """(CV, CT, kind) for ``kind`` (default: :func:`_cage_kind`); a failed solid or interior
    cage under "auto" falls back to the enclosing one."""
    from ..mesh import cage as cage_mod
    from ..mesh.solid_cage import solid_cage

    kind = kind or _cage_kind(SF, cfg)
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


def _build_cage_levels(SV: np.ndarray, SF: np.ndarray, cfg: RegistrationConfig):
    """(CV, CT, kind, fine) for two levels. A grid cage (solid, voxel enclosing) is built at
    ``cfg.cage_tets`` and the coarse cage is its parent cells, of twice the size, so the fine
    cage keeps the fine cells' separation of close parts; ``fine = (FV, FT)``. Other cages:
    the coarse cage has an eighth of the tets and ``fine`` is None (it is refined 1:8)."""
    from ..mesh import cage as cage_mod
    from ..mesh.solid_cage import solid_cells

    kind = _cage_kind(SF, cfg)
    cells = None
    if kind == "solid":
        try:
            cells = solid_cells(SV, SF, target_tets=cfg.cage_tets)
        except MeshError as exc:
            if cfg.cage != "auto":
                raise
            warnings.warn(f"solid cage failed ({exc}); using the enclosing cage")
            kind = "enclosing"
    if kind == "enclosing" and (cfg.cage_method or "voxel") == "voxel":
        cells = cage_mod.voxel_enclosing_cells(SV, SF, cfg.cage_tets, cfg.cage_margin)
    if cells is None:
        coarse = cfg.model_copy(update={"cage_tets": max(50, cfg.cage_tets // 8)})
        return (*_build_cage(SV, SF, coarse, kind), None)
    return (*cells.parents().tets(), kind, cells.tets())


def _in_coarse(CV: np.ndarray, CT: np.ndarray, P: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    """``(tet (len(P),), bary (len(P), 4))``: the coarse cage's tet holding each point of the fine
    cage ``P`` (its ``what``), which nesting guarantees; MeshError for any outside."""
    from ..mesh import embedding

    tet, bary = embedding.locate(CV, CT, P, tol=1e-9)
    if (tet < 0).any():
        raise MeshError(f"{int((tet < 0).sum())} {what} of the fine cage are outside the coarse one")
    return tet, bary


def _barycentric_rows(CV: np.ndarray, CT: np.ndarray, P: np.ndarray) -> sp.csr_matrix:
    """``B (len(P), len(CV))`` with ``B @ CV == P``: the barycentric rows of points inside the cage."""
    tet, bary = _in_coarse(CV, CT, P, "vertices")
    rows = np.repeat(np.arange(len(P)), 4)
    return sp.csr_matrix((bary.ravel(), (rows, CT[tet].ravel())), shape=(len(P), len(CV)))


def _parent_tets(CV: np.ndarray, CT: np.ndarray, FV: np.ndarray, FT: np.ndarray) -> np.ndarray:
    """``(len(FT),)``: the tet of the coarse cage (CV, CT) that holds each fine tet's centroid."""
    return _in_coarse(CV, CT, FV[FT].mean(axis=1), "tets")[0]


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


def _frame(*Vs: np.ndarray) -> tuple[np.ndarray, float]:
    """(c (3,), d): centre and diagonal of the bounding box of all the points ``Vs``."""
    lo = np.min([V.min(axis=0) for V in Vs], axis=0)
    hi = np.max([V.max(axis=0) for V in Vs], axis=0)
    d = float(np.linalg.norm(hi - lo))
    if not np.isfinite(d) or d <= 0.0:
        raise InputError(f"source and target span {d:g} (all their points coincide or overflow); nothing to register")
    return 0.5 * (lo + hi), d


_GRID = 2.0 ** -30   # normalized coordinates are multiples of this (1e-9 of the diagonal)


def _unit(X: np.ndarray, c: np.ndarray, d: float) -> np.ndarray:
    """x̂ = (x − c)/d rounded to multiples of 2⁻³⁰. The same shape in other units then gives the
    same x̂ bit for bit (the unit change itself rounds each coordinate, and the cage and the
    active sets amplify such last-digit differences into visibly different results;
    tests/test_units.py); 2⁻³⁰ of the diagonal is far below a scan's precision."""
    return np.round((np.asarray(X, dtype=float) - c) / d / _GRID) * _GRID


def _normalized(S, c: np.ndarray, d: float):
    """A copy of the Surface ``S`` (and its file's vertices) in the frame x̂ = (x − c)/d."""
    from dataclasses import replace

    f = S.file
    return replace(S, V=_unit(S.V, c, d), file=None if f is None else replace(f, V=_unit(f.V, c, d)))


def _similarity_back(M: np.ndarray, c: np.ndarray, d: float) -> np.ndarray:
    """The 4×4 map x ↦ d·M((x − c)/d) + c: ``M`` of the normalized frame in the input's units."""
    N = np.eye(4)
    N[:3, :3] /= d
    N[:3, 3] = -c / d
    Ninv = np.eye(4)
    Ninv[:3, :3] *= d
    Ninv[:3, 3] = c
    return Ninv @ np.asarray(M, dtype=float) @ N


def _file_of(S):
    from ..mesh.io import MeshFile

    return S.file if S.file is not None else MeshFile(S.path, S.V, S.F, np.arange(len(S.V)))


def _file_landmarks(lm, path, S, mf):
    """Landmarks read in the file's numbering, moved to the repaired surface's numbering."""
    from .correspondences import Landmarks

    src = mf.to_surface[lm.source]
    if (src < 0).any():
        i = int(lm.source[np.flatnonzero(src < 0)[0]])
        raise InputError(f"{path}: source vertex {i} was removed by the repair of {S.path} "
                         f"({'; '.join(S.repairs)}); choose a vertex of a face")
    return Landmarks(src, lm.target, lm.target_vertex)


# automatic landmarks the map leaves within this fraction of the target's diagonal are never
# trimmed: on a pair with consistent landmarks the median residual is small early on; they
# are trimmed from where the schedule ends (estimation.schedule_end)
AUTO_LANDMARK_FLOOR = 0.02


def _auto_landmarks(pmap):
    """The PointMap's consistent anchors as landmarks, each to its matched target vertex."""
    from .correspondences import Landmarks

    if len(pmap.landmarks) < 3:
        return None
    src = pmap.landmarks
    conf = pmap.confidence[src]
    # the surer matches pull harder: relative weights, mean 1, so landmark_weight keeps its meaning
    w = conf / conf.mean() if conf.mean() > 0 else None
    return Landmarks(src, pmap.target_point[src], pmap.target_vertex[src], weight=w)


def _rank_alignments(al, S, T, auto_lm, cfg: RegistrationConfig, matcher):
    """Rank the identity, ``al`` and (with automatic landmarks) the landmarks' rotation and
    translation at the scale √(area T / area S) by a short bounded run each
    (registration.hypotheses): 4 iterations, k ≤ 1.3, a cage of at most 1 000 enclosing tets
    around S aligned by each; a run more than twice the best after one iteration, a fitted one
    within 30° of a fitted one lower then, or one left alone after it, stops there."""
    from ..mesh import hks as hks_mod
    from . import hypotheses
    from .hypotheses import SHORT_RUN

    cands = [hypotheses.Hypothesis("identity", np.eye(4), prior=True), hypotheses.Hypothesis(al.method, al.matrix)]
    if auto_lm is not None:
        scale = float(np.sqrt(hks_mod.surface_area(T.V, T.F) / hks_mod.surface_area(S.V, S.F)))
        cands.append(hypotheses.Hypothesis("matches", hypotheses.matches_similarity(
            S.V[auto_lm.source], auto_lm.target, scale=scale)))
    short = cfg.model_copy(update={"method": "bsi", "iterations": SHORT_RUN.iterations,
                                   "k_max": min(cfg.k_max, SHORT_RUN.k_max), "delta": 0.1, "cage": "enclosing",
                                   "cage_levels": 1, "cage_tets": min(cfg.cage_tets, SHORT_RUN.cage_tets),
                                   "fold_repair": 0, "extrapolate": False})

    def short_run(M):
        SVh = _apply(M, S.V)
        CV, CT, kind = _build_cage(SVh, S.F, short)
        cage = TetMesh(CV, CT)
        W = _embed(cage.V, cage.T, SVh, short, kind)
        match, state = matcher(W), None

        def advance(n: int) -> float:   # the run continued to n iterations in all
            nonlocal state
            state = run_icp(cage, W, match, short, state=state, stop=n, converge=False)   # scored after n
            return state.history[-1]["fit_energy"]

        return advance

    return hypotheses.rank(cands, short_run, metrics.bbox_diagonal(S.V))


def register(source, target, config=None, ground_truth=None, seed: int | None = None,
             progress: bool | Callable[[dict], None] = False, keep_on_interrupt: bool = False) -> RegistrationResult:
    """Register ``source`` S onto ``target`` T by a cage map Φ (paper §6.2).

    Without a landmark file, the confident matches of an intrinsic functional map serve as
    fading landmarks (``auto_correspondences``, mesh.fmap); the start is the best of the
    alignment hypotheses by a short bounded run (``align_hypotheses``, registration.hypotheses).
    After that alignment, the source's surface points are Φ(S) = W U with U the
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
        A Ctrl-C, or a step the solvers fail to solve (SolverError), during the ICP loop after
        its first iteration returns the result of the last completed iteration, measured and
        certified like a finished one, with ``metrics['interrupted_at']`` the iteration it
        stopped (and ``metrics['solver_failure']`` the solver's message); otherwise the
        exception propagates.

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
    from ..mesh.closest import SurfaceIndex
    from . import align as align_mod, correspondences as corr_mod

    cfg = _as_config(config)
    if seed is not None:
        cfg = cfg.model_copy(update={"seed": int(seed)})
    t_all = time.perf_counter()
    timings = {}
    pending = None
    if cfg.auto_correspondences and not cfg.landmarks:
        from ..mesh import fmap
        from .background import Background

        # forked before the inputs are read and before any stage starts a thread pool (none of
        # them needs the map): the child imports pyFM while this process reads the inputs
        pending = Background(fmap.intrinsic_map, prepare=fmap.preload)
    try:
        S = _surface(source, "source")
        T = _surface(target, "target")
        if S.is_point_cloud or len(S.F) == 0:
            raise InputError(f"{S.path}: the source must be a triangle mesh (the target may be a point cloud)")
        for X, role in ((S, "source"), (T, "target")):   # HKS needs a few eigenpairs of each Laplacian
            if len(X.V) < 4:
                raise MeshError(f"{X.path}: the {role} has {len(X.V)} vertices and {len(X.F)} faces (after repairs); "
                                f"registration needs a surface of at least 4 vertices")
        gt = _ground_truth(ground_truth, S, T)   # per file vertex of the source, in the input's units
        S_in, T_in = S, T
        c, d = _frame(_file_of(S).V, _file_of(T).V)
        S, T = _normalized(S, c, d), _normalized(T, c, d)
        s_file, t_file = _file_of(S), _file_of(T)
        lm = None   # read before the work: a bad file is reported at once
        if cfg.landmarks:   # the file's indices, of the source and target as stored
            lm = _file_landmarks(corr_mod.load_landmarks(cfg.landmarks, len(s_file.V), _file_of(T_in).V),
                                 cfg.landmarks, S, s_file)
            lm.target = _unit(lm.target, c, d)
        if cfg.cage_file:
            from ..mesh.io import load_tetmesh

            cage_file = load_tetmesh(cfg.cage_file)

        TF = T.F if len(T.F) else None
        say = _stage_lines(progress)
        pmap = None
        if pending is not None and TF is None:   # a point-cloud target: no map
            pending.close()
            pending = None
        if pending is not None:
            pending.start(S.V, S.F, T.V, TF, vertices=cfg.auto_vertices, anchors=cfg.auto_landmarks)
            say("automatic correspondences (functional map" + (", in a second process)" if pending.forked else ")"))
        scene = corr_mod.target_index(T.V, TF)   # T's closest-point index, for the alignment's fit and the ICP
        t0 = time.perf_counter()
        # scale-normalized signatures (λA, Aφ²) do not change under the alignment's similarity;
        # one common time grid, so that the two signatures are comparable
        hS, hT = hks_mod.hks_pair(S.V, S.F, T.V, TF, n_times=cfg.hks_times, k=cfg.hks_eigenpairs,
                                  vertices=cfg.hks_vertices)
        timings["hks"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if cfg.align != "none":
            say(f"alignment ({cfg.align}{', then short bounded runs from each start' if cfg.align_hypotheses else ''})")
        al = align_mod.align(S.V, S.F, T.V, T.F, method=cfg.align, seed=cfg.seed, target_index=scene)
        t_align = time.perf_counter() - t0
        if pending is not None:
            pmap = pending.result()
            lm = _auto_landmarks(pmap)
            timings["correspondences"] = pmap.seconds   # its own time, beside the stages above when forked
            if lm is None:   # mesh.fmap rejects a mirrored map and one that keeps too few anchors
                say(f"  no landmarks: the map is {'mirrored' if pmap.orientation_kept < 0.5 else 'not consistent'}; "
                    f"closest points alone ({pmap.seconds:.1f} s)")
            else:
                say(f"  {len(lm)} landmarks, {100 * pmap.confident_fraction:.0f} % of the source confident "
                    f"({pmap.seconds:.1f} s)")
    finally:
        if pending is not None:
            pending.close()
    given = cfg   # what config.yaml records: a rerun makes the same choice again
    cfg = cfg.model_copy(update={"iterations": cfg.loop_iterations(pmap is not None and lm is not None)})

    diag = metrics.bbox_diagonal(T.V)
    opts = corr_mod.CorrespondenceOptions(
        hks_weights=cfg.hks_weights, reject_distance=cfg.reject_distance, max_angle=cfg.reject_angle,
        normalize=True, landmarks=lm, landmark_weight=cfg.landmark_weight / max(len(lm), 1) if lm else 0.0,
        landmark_decay=cfg.landmark_decay,
        landmark_trim=cfg.auto_landmark_trim if pmap is not None and lm is not None else None,
        landmark_trim_floor=AUTO_LANDMARK_FLOOR * diag, landmark_trim_from=schedule_end(cfg))

    def matcher(W):
        index = last = None   # the deformed source's closest-point index (built once, then refitted), the last match

        def match(surf: np.ndarray, n: int):
            nonlocal index, last
            index = SurfaceIndex(surf, S.F) if index is None else index.moved(surf)
            # f_fit is a mean over each direction's pairs, in units of the target's diagonal
            last = corr_mod.correspondences(surf, S.F, T.V, TF, scene, hS, hT, opts, iteration=n,
                                            source_index=index, previous=last)
            return last.quadratic(W) * (1.0 / diag ** 2), last.stats, last

        return match

    t0 = time.perf_counter()
    ranking = None
    if cfg.align_hypotheses and cfg.align != "none":
        ranking = _rank_alignments(al, S, T, lm if pmap is not None else None, cfg, matcher)
        if ranking.best.name != cfg.align:
            al = align_mod.alignment_of(ranking.best.matrix, ranking.best.name, S.V, S.F, T.V, T.F, scene)
    SV = _apply(al.matrix, S.V)
    timings["align"] = t_align + time.perf_counter() - t0
    if cfg.align != "none":
        say(f"  start: {al.method} ({timings['align']:.1f} s)")

    t0 = time.perf_counter()
    levels = 1 if cfg.cage_file else cfg.cage_levels   # a given cage is used as it is
    nested = None
    if cfg.cage_file:   # in the source's frame: aligned like the source
        CV, CT = _apply(al.matrix, (cage_file[0] - c) / d), cage_file[1]
        cage_kind = "file"
    elif levels == 2:
        CV, CT, cage_kind, nested = _build_cage_levels(SV, S.F, cfg)
    else:
        CV, CT, cage_kind = _build_cage(SV, S.F, cfg)
    cage = TetMesh(CV, CT)
    W = _embed(cage.V, cage.T, SV, cfg, cage_kind)
    if levels == 2:
        from ..mesh import refine

        if nested is not None:   # the finer grid's cells: each of its tets inside a coarse one
            FV, FT = nested
            refine_P = _barycentric_rows(CV, CT, FV)
            fine = TetMesh(FV, FT)
            W_fine = _embed(fine.V, fine.T, SV, cfg, cage_kind)
            parent = _parent_tets(CV, CT, FV, FT)
        else:
            FV, FT, refine_P = refine.subdivide(CV, CT)
            fine = TetMesh(FV, FT)
            W_fine = refine.refined_embedding(W, FV, FT, SV)
            parent = np.repeat(np.arange(len(CT)), 8)   # subdivide's children, 8 per parent in order
    timings["cage"] = time.perf_counter() - t0
    stop = max(1, cfg.iterations - cfg.fine_iterations) if levels == 2 else None   # the coarse cage's bound
    say(f"cage: {cage_kind}, {cage.m} tets" + (f", then {fine.m} tets for the rest of the {cfg.iterations} "
                                                f"iterations (the first {stop} at most on the coarse one)"
                                                if levels == 2 else "") + f" ({timings['cage']:.1f} s)")

    bar = _progress(progress, cfg)
    coarse_tets = None
    state = run_icp(cage, W, matcher(W), cfg, progress=bar, surface_faces=S.F, rest_surface=SV,
                    keep_on_interrupt=keep_on_interrupt, stop=stop)
    if levels == 2 and state.interrupted is None:
        # the refined cage's vertices where the coarse map puts them: the same map, so within the bound
        coarse_tets = int(cage.m)
        state.U, state.converged = refine.transfer(refine_P, state.U), False
        state.solver_state = refined_warm(state.solver_state, parent)
        cage, W = fine, W_fine
        # the rest of the budget, ended by the fine cage's own test
        state = run_icp(cage, W, matcher(W), cfg, progress=bar, surface_faces=S.F, rest_surface=SV,
                        keep_on_interrupt=keep_on_interrupt, state=state, tolerance=cfg.fine_tolerance)
    if state.interrupted is None:
        try:   # each round replaces the state only once complete
            state = repair_folds(cage, W, matcher(W), cfg, state, SV, S.F, progress=bar)
        except ICPState.STOPS as exc:
            if not keep_on_interrupt:
                raise
            state.stopped_by(exc)
    if hasattr(bar, "close"):
        bar.close()
    timings["matching"] = state.timings["matching"]
    timings["solve"] = state.timings["solve"]

    deformed = W @ state.U
    est = estimation(cfg.method)
    scale = est.distortion_scale(state.scale)
    from ..mesh import embedding

    # the file's own vertices, not rounded to the grid: the written source is the saved map of them
    SV_file = _apply(al.matrix, (_file_of(S_in).V - c) / d)
    W_file = embedding.embed(cage.V, cage.T, SV_file)
    deformed_file = W_file @ state.U
    # back to the input's units
    M_in = _similarity_back(al.matrix, c, d)
    deformed_in = deformed_file * d + c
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

    # per file vertex, like the deformed source written; distances in the input's units
    per_vertex = vertex_maps(SV_file, deformed_file, cage.V, cage.T, per["scaled_isometric"], scene)
    per_vertex["distance"] = per_vertex["distance"] * d
    summary["fit_energy"] = float(state.history[-1]["fit_energy"]) if state.history else float("nan")
    summary["scale"] = float(scale if scale is not None else vol_scale)
    summary.update(est.final(state.stage))
    summary["iterations"] = sum("fold_repair" not in e for e in state.history)
    summary["fold_repair_rounds"] = len(state.history) - summary["iterations"]
    summary["interrupted_at"] = state.interrupted
    summary["solver_failure"] = state.failure
    summary["cage_tets"] = int(cage.m)
    summary["coarse_cage_tets"] = coarse_tets
    summary["cage_kind"] = cage_kind
    summary["certificate"] = state.certificate
    summary["alignment_method"] = al.method
    summary["alignment_hypotheses"] = ranking.summary() if ranking is not None else None
    # flat copies for the sweep store and its reports, which tabulate scalar metrics
    summary["alignment_margin"] = None if ranking is None else summary["alignment_hypotheses"]["margin"]
    summary["confident_fraction"] = None if pmap is None else pmap.confident_fraction
    summary["auto_correspondences"] = None if pmap is None else {
        "landmarks": 0 if lm is None else int(len(lm)), "confident_fraction": pmap.confident_fraction,
        "orientation_kept": float(pmap.orientation_kept), "seconds": float(pmap.seconds)}
    if gt is not None:
        s_in = _file_of(S_in).V
        summary.update(metrics.ground_truth_error(deformed_in, gt))
        summary["gt_initial_mean"] = metrics.ground_truth_error(s_in if cfg.align == "none" else _apply(M_in, s_in),
                                                                gt)["gt_mean"]
    timings["total"] = time.perf_counter() - t_all
    per_tet = {k: per[k] for k in ("sigma_min", "sigma_max", "det", "isometric", "scaled_isometric",
                                    "conformal", "flipped")}
    last = state.last_match
    corr_arrays = {k: getattr(last, k) for k in ("fwd_src", "fwd_pts", "fwd_w", "bwd_tgt", "bwd_pts",
                                                 "bwd_corners", "bwd_bary", "bwd_w", "lm_src", "lm_pts", "lm_w")} \
        if last is not None else {}
    # per vertex of the source file: the final distance to T and the automatic map's confidence
    corr_arrays["vertex_match_distance"] = per_vertex["distance"]
    if pmap is not None:
        to_surface = _file_of(S).to_surface
        conf = np.where(to_surface >= 0, pmap.confidence[np.maximum(to_surface, 0)], np.nan)
        corr_arrays["vertex_confidence"] = conf
    for k in ("fwd_pts", "bwd_pts", "lm_pts"):   # points; the rest are indices and weights
        if corr_arrays.get(k) is not None:
            corr_arrays[k] = np.asarray(corr_arrays[k]) * d + c
    return RegistrationResult(
        method=cfg.method, source_V=_file_of(S_in).V, source_F=s_file.F, target_V=_file_of(T_in).V,
        target_F=t_file.F, deformed_V=deformed_in,
        cage_V=cage.V * d + c, cage_U=state.U * d + c, cage_T=cage.T, alignment=M_in, scale=summary["scale"],
        metrics=summary, history=state.history, timings=timings,
        config=given.model_dump(mode="json"), per_tet=per_tet, per_vertex=per_vertex, correspondences=corr_arrays,
        source_path=S.path if isinstance(source, (str, Path)) else None,
        target_path=T.path if isinstance(target, (str, Path)) else None,
        source_file=S_in.file, repairs={"source": list(S.repairs), "target": list(T.repairs)})


def _ground_truth(spec, S, T):
    if spec is None:
        return None
    SV, TV = _file_of(S).V, _file_of(T).V
    if spec == "same-connectivity":
        if len(SV) != len(TV):
            raise InputError(f"ground truth by shared connectivity needs equal vertex counts: "
                             f"{S.path} has {len(SV)}, {T.path} has {len(TV)}")
        return TV
    from ..mesh.io import load_surface

    G = _file_of(load_surface(spec, allow_point_cloud=True)).V
    if len(G) != len(SV):
        raise InputError(f"{spec}: ground truth needs one point per source vertex ({len(SV)}), has {len(G)}")
    return G


def _stage_lines(progress) -> Callable[[str], None]:
    """With the progress bar (``progress`` True), a line on stderr as each stage before the ICP
    loop starts and ends; otherwise nothing."""
    if progress is not True:
        return lambda msg: None
    import sys

    return lambda msg: print(msg, file=sys.stderr, flush=True)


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
