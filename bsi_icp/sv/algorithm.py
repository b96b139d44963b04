"""Algorithm 2 (paper §5.1): re-choose the maximal convex pieces R_j C_γ by polar decomposition.

Each round n solves the StepProblem with R_j = polar(A_j(x⁽ⁿ⁾)). Since A_j ∈ R_j C_γ for
that R_j whenever A_j ∈ I_γ, the previous iterate is feasible in the next round, so the
objective never increases; for arap the energy's rotations are re-chosen the same way and the
chain f_{n+1}(x_{n+1}) ≤ f_{n+1}(x_n) ≤ f_n(x_n) holds too. Stop when
max_j ‖A_j⁽ⁿ⁺¹⁾ − A_j⁽ⁿ⁾‖_F ≤ ε (the paper's rule) or after ``max_rounds``.

Phase I (Boyd & Vandenberghe §11.4): when the first round is infeasible for the rotations of
the initial guess, the bounds are relaxed by a scalar t (Γ_j + t, γ_j − t) and Algorithm 2
minimizes t until t < 0, which gives a strictly feasible start.

Enforcement: a round whose result fails its certificate (measured from x,
:func:`~bsi_icp.sv.step.certify`) is solved again by an exact backend (the solver's ``exact``);
a round still uncertified is not accepted and ends the run, which returns the last certified
iterate when there is one and is marked uncertified otherwise (``Alg2Result.certified``).

eqc (eq. 15): the τ-feasibility problem at bound k, solved by Algorithm 2; k is reset to the
measured maximal conformal distortion (the paper's rule) or bisected between the best measured
maximum and the largest k where no map was found.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np
import scipy.sparse as sp

from ..errors import InfeasibleError, SolverError
from .polar import closest_rotation
from .step import Bound, StepCertificate, StepProblem, StepResult, WarmStart, certify, pad_columns


@dataclass
class Alg2Result:
    """Output of :func:`algorithm2`: the last accepted iterate, its problem and the history.

    ``x (N,)``; ``problem``: the round built from x's rotations; ``history``: one dict per
    round; ``solver_state``: the :class:`~bsi_icp.sv.step.WarmStart` of the last
    solve; ``interrupted``: a Ctrl-C ended the run (``keep_on_interrupt``), x is the last
    accepted round's (from eqc: the loop was stopped after this, its best map).
    ``certificate``: x's certificate for the round that produced it (or for the first round,
    for x0); ``certified`` is its verdict. ``failed_round``: the round whose result failed its
    certificate also after the exact re-solve (the run stopped there), or None.
    """

    x: np.ndarray
    problem: StepProblem
    history: list = field(default_factory=list)
    converged: bool = False
    phase1_rounds: int = 0
    solver_state: object = None
    interrupted: bool = False
    certificate: StepCertificate | None = None
    failed_round: int | None = None

    @property
    def certified(self) -> bool:
        return self.certificate is not None and self.certificate.certified

    @property
    def objective(self) -> float:
        return self.history[-1]["objective"] if self.history else float("nan")


def algorithm2(make_round: Callable[[np.ndarray], StepProblem], x0: np.ndarray, solver, *,
               max_rounds: int = 20, eps: float = 1e-4, ftol: float = 1e-9,
               callback: Callable[[dict], None] | None = None, warm: WarmStart | None = None,
               phase1: bool = True, keep_on_interrupt: bool = False,
               exact=None) -> Alg2Result:
    """Run Algorithm 2 from ``x0``.

    Parameters
    ----------
    make_round : callable
        ``make_round(R)`` returns the StepProblem for rotations ``R (m, d, d)``.
    x0 : ndarray (N,)
        The start.
    solver : bsi_icp.sv.solvers.base.StepSolver
        Solves each round; its ``result.warm`` starts the next round's solve.
    max_rounds, eps, ftol
        Stop when the largest Frobenius change of a block is ≤ ``eps``, when the objective
        decreases by less than ``ftol`` relative, or after ``max_rounds``.
    warm : WarmStart, optional
        The first round's warm start (default: from x0).
    keep_on_interrupt : bool
        A KeyboardInterrupt after the first accepted round ends the run with the last accepted
        round's x (``interrupted`` set); otherwise, or before it, it propagates.
    exact : StepSolver, optional
        Re-solves a round whose result fails its certificate (default: ``solver.exact``, the
        backend's own choice, clarabel for the conic backends; None there: no re-solve).

    Returns
    -------
    Alg2Result
        A round is accepted when its x is certified and its objective is not larger than the
        previous round's beyond solver tolerance (an exact backend never increases it; the
        check guards approximate ones). The first round not accepted ends the run.
    """
    x = np.asarray(x0, dtype=float).copy()
    probe = make_round(None)
    A = probe.blocks(x)
    R = closest_rotation(A)
    history, prev_obj, converged, n_phase1 = [], None, False, 0
    state = warm
    interrupted = False
    cert, failed = None, None
    for rnd in range(max_rounds):
        try:
            step = _round(rnd, make_round, R, A, x, solver, state, prev_obj, phase1, exact)
        except KeyboardInterrupt:
            if not (keep_on_interrupt and any(h["accepted"] for h in history)):
                raise
            interrupted = True
            break
        entry, res, A_new, n1, prob = step
        n_phase1 += n1
        history.append(entry)
        if res.certified:   # an uncertified x is no start for the next solve
            state = res.warm
        if not entry["accepted"]:
            if not res.certified:
                failed = rnd
                if rnd == 0:
                    # no round was certified: x0 itself may be, for the first round's bounds
                    x0_cert = certify(prob, x, res.certificate.tol)
                    x, cert = (x, x0_cert) if x0_cert.certified else (res.x, res.certificate)
            break
        obj = res.objective
        x, A = res.x, A_new
        cert = res.certificate
        if callback is not None:
            callback(entry)
        small_gain = prev_obj is not None and prev_obj - obj <= ftol * max(1.0, abs(prev_obj))
        prev_obj = obj
        R = closest_rotation(A)
        if entry["max_change"] <= eps or small_gain:
            converged = True
            break
    final = make_round(R)
    return Alg2Result(x, final, history, converged, n_phase1, state, interrupted, cert, failed)


def _certified_solve(solver, exact, prob: StepProblem, warm: WarmStart | None) -> tuple[StepResult, bool]:
    """``solver``'s result for ``prob``, or the exact backend's when the first fails its
    certificate. Returns (result, whether the exact backend was asked)."""
    res = solver.solve(prob, warm=warm)
    if res.certified:
        return res, False
    exact = exact if exact is not None else getattr(solver, "exact", None)
    if exact is None:
        return res, False
    try:
        again = exact.solve(prob, warm=WarmStart(x=res.x))
    except SolverError:
        return res, True
    again.backend = f"{res.backend}>{again.backend}"
    return (again if again.certified or again.certificate.worst < res.certificate.worst else res), True


def _round(rnd, make_round, R, A, x, solver, state, prev_obj, phase1, exact):
    """One round of Algorithm 2 from rotations R; changes nothing outside. Returns (history
    entry, solver result, its blocks, phase-I rounds, the round's problem)."""
    n_phase1 = 0
    prob = make_round(R)
    t0 = time.perf_counter()
    try:
        # the first round is solved relative to the start x (a reference point for the shifted
        # forms of the exact backends), later ones from the previous round's solver state
        res, resolved = _certified_solve(solver, exact, prob, state if state is not None else WarmStart(x=x))
    except InfeasibleError:
        if rnd > 0 or not phase1:
            raise
        x, n_phase1 = phase_one(prob, x, solver, make_round)
        A = prob.blocks(x)
        R = closest_rotation(A)
        prob = make_round(R)
        res, resolved = _certified_solve(solver, exact, prob, None)
    obj = res.objective
    A_new = prob.blocks(res.x)
    change = float(np.max(np.linalg.norm(A_new - A, axis=(1, 2)))) if len(A) else 0.0
    tol = 1e-7 * max(1.0, abs(prev_obj)) if prev_obj is not None else 0.0
    accepted = res.certified and not (prev_obj is not None and obj > prev_obj + tol)
    entry = _entry(rnd, obj, change, res, time.perf_counter() - t0, accepted=accepted, resolved=resolved)
    return entry, res, A_new, n_phase1, prob


def _entry(rnd, obj, change, res, seconds, accepted, resolved) -> dict:
    e = {"round": rnd, "objective": float(obj), "max_change": change, "backend": res.backend,
         "iterations": int(res.iterations), "seconds": seconds, "accepted": accepted,
         "worst_violation": float(res.worst_violation), "certified": bool(res.certified)}
    if resolved:
        e["resolved"] = True
    fallback = getattr(res.info, "fallback", None)
    if fallback is not None:
        e["fallback"] = fallback
    return e


# -------------------------------------------------------------------------------- phase I
def relax(problem: StepProblem, floor: float = -1.0) -> StepProblem:
    """Phase-I problem: append t, bounds Γ_j + t and γ_j − t, minimize t, t ≥ floor."""
    N = problem.N + 1
    col = problem.N

    def shift(b: Bound | None, sign: float) -> Bound | None:
        if b is None:
            return None
        G = pad_columns(b.G, N) + sp.csr_matrix((sign * np.ones(len(b.idx)), (np.arange(len(b.idx)),
                                                 np.full(len(b.idx), col))), shape=(len(b.idx), N))
        return Bound(b.idx, sp.csr_matrix(G), b.g0)

    q = np.zeros(N)
    q[col] = 1.0
    Ain = problem.Ain
    row = sp.csr_matrix(([-1.0], ([0], [col])), shape=(1, N))
    Ain = sp.vstack([pad_columns(Ain, N), row]).tocsr() if Ain is not None else row
    bin_ = np.r_[problem.bin if problem.bin is not None else [], -floor]
    names = dict(problem.names, t=slice(col, col + 1))
    return StepProblem(P=sp.csc_matrix((N, N)), q=q, J=pad_columns(problem.J, N), d=problem.d,
                       j0=problem.j0, upper=shift(problem.upper, 1.0), lower=shift(problem.lower, -1.0),
                       R=problem.R, Aeq=pad_columns(problem.Aeq, N) if problem.Aeq is not None else None,
                       beq=problem.beq, Ain=Ain, bin=bin_, weights=problem.weights, names=names)


def phase_one(problem: StepProblem, x0: np.ndarray, solver, make_round, max_rounds: int = 30,
              margin: float = 1e-6) -> tuple[np.ndarray, int]:
    """Find x strictly feasible for the rotations of its own polar decomposition.

    Returns (x, rounds). Raises InfeasibleError naming the best t reached when t stays ≥ 0.
    """
    solver = getattr(solver, "phase1", solver)  # a working-set solver hands over its inner one
    x = np.r_[x0, _violation(problem, x0) * 1.1 + 1e-3]  # strictly feasible for the relaxation
    best = np.inf
    for rnd in range(max_rounds):
        R = closest_rotation(problem.blocks(x[:-1]))
        relaxed = relax(make_round(R))
        res = solver.solve(relaxed, warm=WarmStart(x=x))
        t = res.x[-1]
        x = res.x
        if t < -margin:
            return x[:-1], rnd + 1
        if t >= best - 1e-9 * max(1.0, abs(best)):
            break
        best = t
    raise InfeasibleError(f"no map satisfies the bounds from this start: phase I stopped at "
                          f"t = {x[-1]:.3g} > 0 (the bounds would need to be relaxed by that much); "
                          "loosen k, move the handles less, or use soft handles")


def _violation(problem: StepProblem, x: np.ndarray) -> float:
    """The least t ≥ 0 with σmax(A_j) ≤ Γ_j + t and λmin(sym R_jᵀA_j) ≥ γ_j − t at x."""
    gaps = [g for g in problem.bound_gaps(x) if g is not None]
    return max([0.0] + [float(-g.min()) for g in gaps])


# ------------------------------------------------------------------------------------ eqc
def eqc(build_at_k: Callable[[float], object], U0: np.ndarray, solver,
        conformal: Callable[[np.ndarray], float], *, k0: float = 50.0, max_outer: int = 30,
        rel_tol: float = 1e-3, bisect: bool = True, max_rounds: int = 20, eps: float = 1e-4,
        callback: Callable[[dict], None] | None = None,
        keep_on_interrupt: bool = False) -> tuple[np.ndarray, list, Alg2Result]:
    """Extremal quasiconformal map by the τ-feasibility loop of eq. (15).

    ``build_at_k(k)`` returns a problem template for the eqc space at bound k with
    ``round(R) -> StepProblem``, ``initial_x(U) -> x`` and ``U(x)``; ``conformal(U)`` is the
    measured max_j σmax/σmin. Each outer iteration runs Algorithm 2 on (15) at bound k from the
    best map found so far. An end with τ ≤ 0 is a map whose measured maximum ``hi`` is < k
    (feasible); an end with τ > 0 means none was found at k, so k becomes the lower bracket
    ``lo`` (start 1, the least conformal distortion there is).

    Paper rule (``bisect=False``): k ← the measured maximum, until it decreases by less than
    ``rel_tol`` relative. Bisection (default): the distortion is quasi-convex, and the paper's
    rule can crawl, because at τ < 0 the slack is absolute and (15) also lowers τ by inflating
    tets, which leaves their ratio unchanged; so k ← (lo + hi)/2, stopping when
    hi − lo ≤ ``rel_tol``·hi. Every step halves the bracket at least (a feasible end has
    measured < k). ``lo`` is where Algorithm 2, a local method, found no map, not a proof.
    Returns (U of the best map, history of {outer, k, tau, measured, feasible, lo, hi, rounds},
    its Algorithm 2 result). ``keep_on_interrupt``: a KeyboardInterrupt after the first outer
    iteration ends the loop with the best map of the completed ones, and that result's
    ``interrupted`` is set; otherwise, or before it, it propagates.
    """
    k = float(k0)
    U = np.asarray(U0, dtype=float)
    hist, last = [], None
    lo, hi = 1.0, np.inf
    try:
        for outer in range(max_outer):
            tmpl = build_at_k(k)
            res = algorithm2(tmpl.round, tmpl.initial_x(U), solver, max_rounds=max_rounds, eps=eps)
            tau = float(res.x[res.problem.names["tau"]][0])
            Uk = tmpl.U(res.x)
            measured = conformal(Uk)
            feasible = tau <= 0
            improved = feasible and measured < hi * (1 - rel_tol)
            if not feasible and np.isfinite(hi):
                lo = max(lo, k)
            if measured < hi and (feasible or np.isfinite(hi)) or last is None:
                # keep the map of least measured distortion (an end with τ > 0 may still beat hi)
                U, last = Uk, res
                if feasible or np.isfinite(hi):
                    hi = min(hi, measured)
            hist.append({"outer": outer, "k": k, "tau": tau, "measured": measured, "feasible": feasible,
                         "lo": lo, "hi": float(hi), "rounds": len(res.history)})
            if callback is not None:
                callback(hist[-1])
            if not np.isfinite(hi):
                k = max(measured, k) if not feasible else measured
                continue
            if not bisect:  # the paper's rule
                if not improved:
                    break
                k = hi
            else:
                if hi - lo <= rel_tol * hi:
                    break
                k = 0.5 * (lo + hi)
    except KeyboardInterrupt:
        if not (keep_on_interrupt and last is not None):
            raise
        last.interrupted = True
    return U, hist, last
