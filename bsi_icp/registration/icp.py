"""The non-rigid ICP loop of paper §6.2, one loop for both methods.

Each iteration alternates closest-point matching with a deformation step of the cage map
Φ = Φ_U (the surface is Φ(S) = W U): a few rounds of Algorithm 2 warm-started from the last
iterate, on the step problem of the method's :class:`~bsi_icp.registration.estimation.Estimation`
(bsi-ICP: k-bsi with k⁽ⁿ⁾ growing; baseline: ARAP with λ_r⁽ⁿ⁾ shrinking).

f_fit is the HKS-weighted bidirectional closest-point energy (eq. 16), normalized by the
total weight and the squared diagonal of the target's bounding box.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from .. import metrics
from ..errors import SolverError
from ..mesh import folds
from ..mesh.tetmesh import TetMesh
from ..sv.algorithm import algorithm2
from ..sv.step import Quadratic
from .config import RegistrationConfig
from .estimation import Estimation, Stage, estimation


@dataclass
class ICPState:
    """What the loop carries: cage positions U (n_c, 3), bsi scale s, history, timings."""

    U: np.ndarray
    scale: float = 1.0
    k: float = 1.0
    lambda_r: float = 0.0
    history: list = field(default_factory=list)
    timings: dict = field(default_factory=lambda: {"matching": 0.0, "solve": 0.0})
    last_match: object = None
    certificate: dict = field(default_factory=dict)
    interrupted: int | None = None   # the iteration a Ctrl-C or a solver failure stopped (``keep_on_interrupt``)
    failure: str | None = None       # the step solver's error that stopped it (None: a Ctrl-C, or none)
    converged: bool = False          # the loop ended by its stopping test
    solver_certified: bool | None = None   # the last round's own certificate (None: not reported)
    solver_state: object = None      # the last step's solver WarmStart, which the next step starts from

    @property
    def stage(self) -> Stage:
        return Stage(self.k, self.lambda_r)

    # what ends a run early and keeps its last completed iteration (``keep_on_interrupt``)
    STOPS = (KeyboardInterrupt, SolverError)

    def stopped_by(self, exc: BaseException) -> None:
        """Mark the run ended by ``exc`` (one of ``STOPS``) at its first iteration not completed."""
        self.interrupted = len(self.history)
        self.failure = str(exc) if isinstance(exc, SolverError) else None


def run_icp(cage: TetMesh, W: sp.csr_matrix, match: Callable[[np.ndarray, int], tuple[Quadratic, dict, object]],
            cfg: RegistrationConfig, progress: Callable[[dict], None] | None = None,
            surface_faces: np.ndarray | None = None, rest_surface: np.ndarray | None = None,
            keep_on_interrupt: bool = False, state: ICPState | None = None,
            stop: int | None = None, converge: bool = True, tolerance: float | None = None) -> ICPState:
    """Run the ICP loop of ``cfg.method`` on the cage.

    ``match(deformed_surface (n_S, 3), iteration) -> (fit Quadratic over U.ravel(), stats, raw)``
    returns the normalized fitting quadratic of the current correspondences.
    ``keep_on_interrupt``: a KeyboardInterrupt, or a SolverError of a step (``failure`` then
    holds its message), after at least one completed iteration ends the loop and returns the
    state of the last completed iteration (certified like any other), with ``interrupted`` set
    to the iteration it stopped; otherwise it propagates.
    ``state``: continue from this state (its ``U`` on this cage, its history counting the
    iterations done) instead of the rest pose; ``stop``: end before this iteration (default
    ``cfg.iterations``), or once converged when ``converge``; ``tolerance``: the stopping test's
    (default ``cfg.tolerance``).

    Converged: the schedule is complete (k at k_max, or λ_r at λ_r_min) and in each of the
    last ``cfg.patience`` iterations the mean closest-point distance of the matching
    (``stats["mean_distance"]``, before its step) came within ``tolerance`` (relative) of
    the least one seen so far, or above it. Several iterations, because the distance may rise
    for one as matches move along the target while the map still improves; not the fit
    energy, which also falls as the landmark weights fade.
    """
    state = ICPState(U=cage.V.copy()) if state is None else state
    tolerance = cfg.tolerance if tolerance is None else tolerance
    est = estimation(cfg.method)
    solver = est.solver(cfg)
    best, stalled, warm = None, 0, state.solver_state
    fold_counter = folds.FoldCounter(rest_surface, surface_faces) \
        if surface_faces is not None and rest_surface is not None else None
    for n in range(len(state.history), cfg.iterations if stop is None else min(stop, cfg.iterations)):
        try:
            dist, warm = _iteration(n, state, cage, W, match, cfg, est, solver, warm,
                                    progress, surface_faces, rest_surface, fold_counter)
        except ICPState.STOPS as exc:
            if not (keep_on_interrupt and state.history):
                raise
            state.stopped_by(exc)
            break
        flat = best is not None and dist > best * (1.0 - tolerance)
        stalled = stalled + 1 if flat and est.at_end_of_schedule(cfg, state.stage) else 0
        best = dist if best is None else min(best, dist)
        if converge and stalled >= cfg.patience:
            state.converged = True
            break
    return state


def _iteration(n, state: ICPState, cage, W, match, cfg, est: Estimation, solver, warm, progress,
               surface_faces, rest_surface, fold_counter):
    """One matching + deformation step; ``state`` is changed only once the step is complete.
    Returns (the mean matched distance of its matching, the solver's warm state)."""
    t0 = time.perf_counter()
    surf = W @ state.U
    fit, stats, raw = match(surf, n)
    t1 = time.perf_counter()
    extra = fit * cfg.lambda_fit
    stage = est.stage(cfg, n, state.stage)
    tmpl = est.template(cage, extra, cfg, stage)
    x0 = tmpl.initial_x(state.U)
    if warm is not None and warm.x is None:   # a carried working set (refined_warm): measured at the start
        warm = warm.replace(x=x0)
    res = algorithm2(tmpl.round, x0, solver, max_rounds=cfg.rounds, eps=0.0, ftol=0.0, warm=warm)
    t2 = time.perf_counter()
    # the step's results, then the state in one go (an interrupt before it keeps the last one)
    new = ICPState(U=tmpl.U(res.x), scale=state.scale, k=stage.k, lambda_r=stage.lambda_r,
                   solver_state=res.solver_state)
    if "s" in tmpl.layout.names:
        new.scale = float(res.x[tmpl.layout.names["s"]][0])
    certificate = est.certificate(res)
    fit_value = fit.value(new.U.ravel())
    entry = _iteration_entry(n, est, new, cage, fit_value, stats, t2 - t0, res)
    if fold_counter is not None:
        deformed = W @ new.U
        new_folds, reversed_ = fold_counter.measure(deformed)
        entry["surface_normals_reversed"] = int(reversed_.sum())
        entry["surface_folds"] = int(new_folds.sum())
    _commit(state, new, certificate, raw, entry, t1 - t0, t2 - t1, progress)
    # duals carry over: the cones change little between iterations
    return float(stats.get("mean_distance", fit_value)), res.solver_state


REFINED_START_SHIFT = 0.1   # the least eigenvalue the first fine step's starting slacks are raised to


def refined_warm(warm, parent: np.ndarray):
    """The warm start of a step on a refined cage whose tet j lies in tet ``parent[j]`` of the
    cage ``warm`` was solved on: each fine tet's bounds start in the working set where its
    parent's were (the carried map has the parent's Jacobian), measured at the new start x,
    with the interior point's starting slacks raised to ``REFINED_START_SHIFT``. None when
    ``warm`` has no working set."""
    from ..sv.step import WarmStart, WorkingSet

    ws = getattr(warm, "working", None)
    if ws is None:
        return None
    parent = np.asarray(parent, np.int64)
    # the carried map puts every child of a tight parent on its bound: the interior point starts
    # further inside (first fine step: 33 Newton iterations instead of 42 on camel 06 → 01, 24
    # instead of 29 on the human pair; 0.5 gave 32 and 32)
    return WarmStart(working=WorkingSet(m=len(parent), tight=ws.tight[:, parent], band=ws.band[:, parent],
                                        active=None if ws.active is None else ws.active[:, parent]),
                     start_shift=REFINED_START_SHIFT)


def _commit(state: ICPState, new: ICPState, certificate: dict, raw, entry: dict, matching_s: float,
            solve_s: float, progress) -> None:
    """Replace ``state``'s map and stage by ``new``'s and record the step, in one go (an
    interrupt before it keeps the last step)."""
    state.U, state.scale, state.k, state.lambda_r = new.U, new.scale, new.k, new.lambda_r
    state.certificate, state.last_match = certificate, raw
    state.solver_state = new.solver_state
    state.solver_certified = entry.get("certified")
    state.timings["matching"] += matching_s
    state.timings["solve"] += solve_s
    state.history.append(entry)
    if progress is not None:
        progress(entry)


def _iteration_entry(n, est: Estimation, state: ICPState, cage, fit_value, stats, seconds, res) -> dict:
    A = cage.jacobians(state.U)
    per = metrics.tet_distortion(A, est.distortion_scale(state.scale), compiled=True)
    e = {"iteration": n, "fit_energy": float(fit_value), "max_isometric": float(per["isometric"].max()),
         "max_scaled_isometric": float(per["scaled_isometric"].max()), "flipped": int(per["flipped"].sum()),
         "seconds": float(seconds), "rounds": len(res.history)}
    e.update(est.entry(state.stage, state.scale))
    e.update({k: v for k, v in stats.items() if isinstance(v, (int, float))})
    certified = getattr(res, "certified", None)   # the typed step result's flag, where it has one
    if certified is None and res.history and "certified" in res.history[-1]:
        certified = res.history[-1]["certified"]
    if certified is not None:
        e["certified"] = bool(certified)
    return e


def repair_folds(cage: TetMesh, W: sp.csr_matrix, match: Callable[[np.ndarray, int], tuple[Quadratic, dict, object]],
                 cfg: RegistrationConfig, state: ICPState, rest_surface: np.ndarray, surface_faces: np.ndarray,
                 progress: Callable[[dict], None] | None = None) -> ICPState:
    """Re-solve the last step while the deformed surface has new folds (bsi only).

    A fold is a crease of S made sharper (mesh.folds), which a bounded injective map may do.
    Round r = 1 … ``cfg.fold_repair`` tightens the bound of the tets T_f that hold a vertex of
    a folded triangle or of its edge-neighbours to k_j = 1 + (k − 1)·c^r with
    c = ``cfg.fold_tightening`` (kept once tightened) and takes the step again from the current
    map with the current correspondences. As k_j → 1 those tets move by one similarity, which keeps every dihedral
    angle among them, so the folds in T_f go. The rounds are iterations of the history
    (``"fold_repair": r``); the bound of every other tet is unchanged (docs/guarantee.md,
    "Fold repair", has the measurements).
    """
    from ..mesh import embedding

    if cfg.method != "bsi" or cfg.fold_repair == 0 or not (state.history and state.history[-1].get("surface_folds")):
        return state   # nothing to repair
    counter = folds.FoldCounter(rest_surface, surface_faces)
    a, b = counter.pairs
    est = estimation(cfg.method)
    solver = est.solver(cfg)
    k_tet = np.full(cage.m, np.inf)   # inf: the global k
    surf = W @ state.U
    mask = counter.new_folds(surf)
    for r in range(1, cfg.fold_repair + 1):
        folded = np.flatnonzero(mask)
        if len(folded) == 0:
            break
        tris = np.unique(np.concatenate([folded, b[np.isin(a, folded)], a[np.isin(b, folded)]]))
        tet, _ = embedding.locate(cage.V, cage.T, rest_surface[np.unique(counter.F[tris])])
        tet = np.unique(tet[tet >= 0])
        k_tet[tet] = np.minimum(k_tet[tet], 1.0 + (state.k - 1.0) * cfg.fold_tightening ** r)
        n = len(state.history)
        t0 = time.perf_counter()
        fit, stats, raw = match(surf, n)
        t1 = time.perf_counter()
        stage = state.stage
        tmpl = est.template(cage, fit * cfg.lambda_fit, cfg, stage, k_tet=k_tet)
        # from the last step's working set: only the tightened tets' bounds are new
        res = algorithm2(tmpl.round, tmpl.initial_x(state.U), solver, max_rounds=cfg.rounds, eps=0.0, ftol=0.0,
                         warm=state.solver_state)
        t2 = time.perf_counter()
        new = ICPState(U=tmpl.U(res.x), scale=float(res.x[tmpl.layout.names["s"]][0]), k=stage.k,
                       lambda_r=stage.lambda_r, solver_state=res.solver_state)
        entry = _iteration_entry(n, est, new, cage, fit.value(new.U.ravel()), stats, t2 - t0, res)
        surf = W @ new.U
        mask, reversed_ = counter.measure(surf)
        entry["surface_normals_reversed"] = int(reversed_.sum())
        entry["surface_folds"] = int(mask.sum())
        entry["fold_repair"] = r
        entry["fold_repair_tets"] = int(np.isfinite(k_tet).sum())
        _commit(state, new, est.certificate(res), raw, entry, t1 - t0, t2 - t1, progress)
    return state
