"""A primal-dual interior point method built for the StepProblem: many tiny LMIs, one sparse x.

The step problem (paper eq. 12) in conic form, relative to a reference point x_ref (x = x_ref + d),

    minimize ½dᵀPd + q'ᵀd   s.t.   s_i = M_i(d) ⪰ 0  (one 6×6 upper and one 3×3 lower LMI per
                                   bounded tet),  s_ℓ = bin − Ain x ≥ 0,  fixed unknowns d_F,

with M_i(d) = Σ_a C_ia (Z_i d + z0_i)_a the block's matrix (:mod:`.ipm_blocks`). The cone
variables are eliminated first, as in CVXOPT's ``coneqp``: with the Nesterov-Todd scaling of
each block (:mod:`.ipm_scaling`), the Newton system reduces to one N×N sparse matrix
(:mod:`.ipm_newton`), factored once per iteration and used by every direction of that
iteration (:mod:`.ipm_direction`).

Each iteration is Mehrotra's predictor-corrector, with two changes for many small cones:
σ = (1 − α_aff)³ takes α_aff as the ``aff_quantile`` quantile of the blocks' own affine steps,
not their minimum, and up to ``correctors`` Gondzio centrality correctors follow on the same
factor, pushing the blocks whose trial products λ∘λ leave [β₀σμ, β₁σμ] back into that band; a
corrector is kept when it lengthens the step by ``gain`` of what it aimed at. Correctors are
tried when the factor has at least ``corr_fill`` nonzeros per column (a factorization then
costs hundreds of solves).

The iterates stay in the interior of the cones (step to ``step`` of the boundary); the method
stops when the relative primal and dual residuals are ≤ ``tol`` and the gap, which bounds
f(x) − f*, is ≤ ``opt_tol`` relative to the full objective f(x), or ≤ ``tol`` relative to the
objective in d and ≤ ``fgap_max`` relative to f(x). Selection equalities (hard handles) are
eliminated; a problem with general equalities raises SolverError so that the caller can use
clarabel. Where it starts: :mod:`.ipm_start`.
"""

from __future__ import annotations

import functools
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ...errors import SolverError
from ..step import StepProblem, StepResult, certify
from . import ipm_kernels as kern
from .base import SolveInfo, WarmStart, as_warm, settings_of
from .clarabel import reference_point
from .ipm_blocks import lmi_groups
from .ipm_direction import NewtonStep
from .ipm_newton import BorderedFactor, NewtonAssembler
from .ipm_scaling import nt_scaling, pairs
from .ipm_start import (InteriorState, Iterate, cold_start, lower_rotations, mean_turn,  # noqa: F401
                        record_state, start_shift, state_start)


@dataclass(frozen=True)
class IPMSettings:
    """Settings of :class:`IPMSolver`.

    Stopping: ``tol`` relative primal/dual residual and gap (objective scaled to order one,
    relative to the warm iterate); ``dual_tol`` the dual residual's own (None: ``tol``), which
    a caller that needs a good step rather than the optimum loosens (the primal residual is
    what ``margin`` is sized for); ``opt_tol`` the gap relative to |f(x)| that also stops the
    solve; ``fgap_max`` the most a gap ≤ ``tol`` relative to the objective in d may be relative
    to |f(x)|; ``max_iter``; ``cert_tol`` the relative residual the certificate allows.
    Bounds: ``margin`` relative tightening of the block bounds, so that the residual left at
    ``tol`` cannot put a block outside its bound.
    Start: ``start_shift`` the least eigenvalue of the starting slacks (None: 1e-2 from a warm
    iterate, 0.5 cold or after the rotations turned by more than ``cold_turn`` radians);
    ``mu_min`` and ``dual_scale`` the range and factor of the starting duals' scales
    (:func:`.ipm_start.cold_start`); ``state_gap``: with ``WarmStart.keep_state`` the solve
    returns the iterate of its first iteration whose relative gap is ≤ this
    (``IPMInfo.state``); ``state_max_iter`` the iterations a start from such an iterate gets
    before it is abandoned for a start from its x.
    Step: ``step`` the fraction of the way to the cone boundary; ``correctors``, ``aspire``,
    ``beta``, ``gain``, ``aff_quantile``, ``corr_fill``: the centrality correctors (at most
    ``correctors`` per iteration, each aiming at α + ``aspire``, band ``beta`` × σμ, kept when
    the step grows by ``gain`` of the aim), the quantile of the blocks' affine steps that sets
    σ, and the factor's nonzeros per column from which correctors are tried.
    ``threads``: numba threads for the block kernels (None: all; with CHOLMOD, 1 below
    ``IPMSolver.THREADS_MIN`` blocks). ``verbose`` prints one line per iteration.
    """

    tol: float = 1e-8
    opt_tol: float = 1e-7
    dual_tol: float | None = None
    max_iter: int = 80
    margin: float = 1e-7
    step: float = 0.99
    verbose: bool = False
    dual_scale: float = 1.0
    mu_min: float = 1e-2
    threads: int | None = None
    start_shift: float | None = None
    cold_turn: float = 0.3
    correctors: int = 3
    aspire: float = 0.3
    beta: tuple = (0.1, 10.0)
    gain: float = 0.1
    aff_quantile: float = 0.01
    corr_fill: float = 400.0
    fgap_max: float = 1e-4
    state_gap: float = 1e-2
    state_max_iter: int = 25
    cert_tol: float = 1e-9


@dataclass
class IPMInfo(SolveInfo):
    """``residuals``: the last iteration's (primal, dual, gap), relative; ``correctors``: the
    centrality correctors kept; ``state``: the iterate kept for a later solve (None unless
    asked for); ``state_start``: True when the solve started from ``WarmStart.state``, a
    string when that start failed and the solve restarted from x; ``factor``: the sparse
    Cholesky used."""

    residuals: tuple = ()
    correctors: int = 0
    state: InteriorState | None = None
    state_start: bool | str = False
    factor: str | None = None


@functools.lru_cache(maxsize=1)
def _blas_pools():
    """threadpoolctl's controller of the loaded thread pools, scanned once (a scan of the
    loaded libraries took 2-4 ms, once per step solve: 0.2 s of a registration of the human
    test pair under pyinstrument)."""
    import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS, which the solves limit)
    from threadpoolctl import ThreadpoolController

    return ThreadpoolController()


class IPMSolver:
    """``solve(problem, warm=None) -> StepResult``: the structured primal-dual interior point.

    Parameters
    ----------
    settings : IPMSettings, optional
        All settings (defaults when None).
    **overrides
        Fields of :class:`IPMSettings` by name, replacing those of ``settings``.
    """

    name = "ipm"
    THREADS_MIN = 4000  # LMI blocks

    def __init__(self, settings: IPMSettings | None = None, **overrides):
        self.settings = settings_of(IPMSettings, settings, overrides)
        self._factor = None  # the last solve's BorderedFactor, reused on the same pattern
        # the ordering the first analysis of each size chose, kept for that size's later patterns
        # (the steps on one cage): SPDFactor's choice by fill analyses a pattern twice
        self._orderings: dict[int, str] = {}
        self._exact = None

    @property
    def exact(self):
        """The clarabel backend: Algorithm 2 asks it when a result fails its certificate."""
        if self._exact is None:
            from .clarabel import ClarabelSolver

            self._exact = ClarabelSolver()
        return self._exact

    def solve(self, problem: StepProblem, warm: WarmStart | None = None) -> StepResult:
        # The compiled kernels use numba's threads; BLAS threads beside them (einsum, SuperLU)
        # only contend for the same cores.
        import numba

        from . import spd

        warm = as_warm(warm)
        before = numba.get_num_threads()
        blocks = sum(len(b.idx) for b in (problem.upper, problem.lower) if b is not None)
        small = blocks < self.THREADS_MIN and spd.default_backend() == "cholmod"
        threads = self.settings.threads
        want = threads if threads is not None else (1 if small else before)
        numba.set_num_threads(max(1, min(int(want), numba.config.NUMBA_NUM_THREADS)))
        try:
            with _blas_pools().limit(limits={"libscipy_openblas": 1}):
                try:
                    return self._solve(problem, warm)
                except SolverError:
                    if warm.state is None:
                        raise
                    # a start from an earlier iterate that fails is retried from its x alone
                    res = self._solve(problem, warm.replace(state=None))
                    res.info.state_start = "failed; restarted from x"
                    return res
        finally:
            numba.set_num_threads(before)

    def _solve(self, problem: StepProblem, warm: WarmStart) -> StepResult:
        cfg = self.settings
        t0 = time.perf_counter()
        N = problem.N
        x_ref = reference_point(problem, warm)
        warm_x = x_ref is not None
        if x_ref is None:
            x_ref = np.zeros(N)
        # ---- equalities: only selections (hard handles) are eliminated
        fixed = np.zeros(N, dtype=bool)
        d = np.zeros(N)
        if problem.Aeq is not None and problem.Aeq.shape[0]:
            A = sp.csr_matrix(problem.Aeq)
            A.eliminate_zeros()
            if np.any(np.diff(A.indptr) != 1):
                raise SolverError("ipm: general equality constraints are not supported; use clarabel")
            cols = A.indices
            fixed[cols] = True
            d[cols] = np.asarray(problem.beq, dtype=float) / A.data - x_ref[cols]
        free = np.flatnonzero(~fixed)
        # ---- objective, relative to x_ref and scaled to order one
        P = sp.csr_matrix(problem.P)
        q = np.asarray(problem.q, dtype=float) + P @ x_ref
        mag = max(np.abs(P.data).max() if P.nnz else 0.0, np.abs(q).max() if N else 0.0, 1e-300)
        P, q = P / mag, q / mag
        f_ref = problem.objective(x_ref) / mag    # f(x_ref + d) = mag (f_ref + ½dᵀPd + qᵀd)
        groups = lmi_groups(problem, x_ref, cfg.margin)
        Ain = sp.csr_matrix(problem.Ain) if problem.Ain is not None and problem.Ain.shape[0] else None
        hin = (np.asarray(problem.bin, dtype=float) - Ain @ x_ref) if Ain is not None else np.zeros(0)
        deg = sum(g.k * g.p for g in groups) + len(hin)
        if deg == 0:
            raise SolverError("ipm: the problem has no cone constraint; use the direct backend")
        # ---- start: an earlier solve's iterate (the previous relaxation of the same round), or
        # the slacks at the reference point pushed into the interior with central duals
        state = warm.state
        if state is not None and len(state.x) != N:
            state = None
        if state is not None:
            it_ = state_start(state, groups, d, free, x_ref, mag, Ain, hin)
        else:
            shift = start_shift(cfg.start_shift, cfg.cold_turn, problem, warm, warm_x)
            it_, mus, floor = cold_start(groups, d, free, P, q, Ain, hin, shift, cfg.mu_min, cfg.dual_scale)
            if cfg.verbose:
                print(f"ipm start mus {mus} floor {floor:.2e} |q| {np.abs(q[free]).max():.2e}")
        d, S, Y, s_in, y_in = it_.d, it_.S, it_.Y, it_.s_in, it_.y_in
        hscale = max(1.0, max((np.abs(g.z0).max() for g in groups), default=0.0),
                     np.abs(hin).max(initial=0.0))
        qscale = max(1.0, np.abs(q[free]).max(initial=0.0))
        reg = 1e-13 * max(1.0, np.abs(P.diagonal()).max(initial=0.0))
        status, it, history, n_corr = "max_iter", 0, [], 0
        dual_tol = cfg.tol if cfg.dual_tol is None else cfg.dual_tol
        state_out = None
        lu = None
        asm = NewtonAssembler(P, groups, Ain, N)
        all_free = len(free) == N
        # a start from an earlier iterate that has not converged in ``state_max_iter``
        # iterations is abandoned (and retried from x by :meth:`solve`)
        max_iter = cfg.max_iter if state is None else min(cfg.max_iter, cfg.state_max_iter)
        for it in range(1, max_iter + 1):
            # residuals: r_x = P d + q + Gᵀy (G = −M_lin on blocks, Ain on rows), r_z = G d + s − h
            rx = P @ d + q
            for g, y in zip(groups, Y):
                rx -= g.adjoint(y)
            if Ain is not None:
                rx += Ain.T @ y_in
            rz = [s - g.M(d) for g, s in zip(groups, S)]
            rz_in = (Ain @ d + s_in - hin) if Ain is not None else np.zeros(0)
            gap = sum(float(np.einsum("kij,kij->", s, y)) for s, y in zip(S, Y)) + float(s_in @ y_in)
            mu = gap / deg
            pobj = 0.5 * d @ (P @ d) + q @ d
            pres = max([np.abs(r).max() for r in rz] + [np.abs(rz_in).max(initial=0.0)]) / hscale
            dres = np.abs(rx[free]).max(initial=0.0) / qscale
            rgap = gap / max(1.0, abs(pobj))
            fgap = gap / max(abs(f_ref + pobj), 1e-300)   # relative to the full objective f(x)
            history.append((pres, dres, rgap))
            if warm.keep_state and state_out is None and rgap <= cfg.state_gap:
                state_out = record_state(groups, x_ref + d, Iterate(d, S, Y, s_in, y_in), mu, mag)
            if cfg.verbose:
                print(f"ipm {it:3d} pobj {pobj:+.10e} pres {pres:.1e} dres {dres:.1e} gap {rgap:.1e} fgap {fgap:.1e}")
            if pres <= cfg.tol and dres <= dual_tol and (fgap <= cfg.opt_tol
                                                         or (rgap <= cfg.tol and fgap <= cfg.fgap_max)):
                status = "solved"
                break
            if it > 25 and pres > 1e3 * cfg.tol and pres > 0.5 * history[-11][0]:
                # the primal residual has stopped falling: most likely an infeasible round
                # (Algorithm 2's first round from rotations of the rest pose). No certificate is
                # attempted here: the caller hands the round to clarabel, which has one.
                status = "stalled (infeasible?)"
                break
            # scaling and the reduced matrix
            try:
                scal = [nt_scaling(s, y) for s, y in zip(S, Y)]
            except np.linalg.LinAlgError:
                status = "numerical"
                break
            Kfull = asm.matrix([g.local_schur(sc.G) for g, sc in zip(groups, scal)],
                               (y_in / s_in) if Ain is not None else None, reg)
            Kf = Kfull if all_free else sp.csc_matrix(Kfull[free][:, free])
            try:
                if lu is None:
                    # the factor of the previous solve is reused when the pattern is the same
                    # (the rounds of one Algorithm 2 run): its ordering and symbolic analysis
                    # are not redone
                    old = self._factor
                    if old is not None and old.same_pattern(Kf):
                        lu = old.refactor(Kf)
                    else:
                        lu = BorderedFactor(Kf, ordering=self._orderings.get(Kf.shape[0]))
                        if lu.ordering is not None:
                            self._orderings.setdefault(Kf.shape[0], lu.ordering)
                    self._factor = lu
                else:
                    lu.refactor(Kf)
            except (RuntimeError, np.linalg.LinAlgError):
                status = "numerical"
                break
            newton = NewtonStep(groups, scal, rx, rz, rz_in, Ain, s_in, y_in, lu.solve, free)
            lam_in = newton.lam_in
            # predictor
            ds_aff = []
            for g, sc in zip(groups, scal):
                ds = np.zeros((g.k, g.p, g.p))
                ds[:, np.arange(g.p), np.arange(g.p)] = -sc.lam ** 2
                ds_aff.append(ds)
            aff = newton.direction(ds_aff, -lam_in ** 2, full=False)
            a_aff = newton.step_length(aff)
            # correctors where a solve costs little beside a factorization (Gondzio's rule, on
            # the factor's mean column count: a factorization costs about that many solves)
            n_try = cfg.correctors if lu.spd.nnz >= cfg.corr_fill * len(free) else 0
            if n_try and cfg.aff_quantile > 0.0:
                # σ from a quantile of the blocks' own affine steps, not their minimum: a tail
                # of badly centred blocks would otherwise hold μ's decrease back for all
                # (from every ``stride``-th block: a quantile needs no more than 2¹⁴ samples)
                per = []
                for g, sc, st, zt in zip(groups, scal, aff.dS_scaled, aff.dY_scaled):
                    pick = slice(None, None, max(1, g.k >> 14))
                    lam_s = np.ascontiguousarray(sc.lam[pick])
                    per.append(np.minimum(kern.block_steps(lam_s, np.ascontiguousarray(st[pick]), pairs(g.p)),
                                          kern.block_steps(lam_s, np.ascontiguousarray(zt[pick]), pairs(g.p))))
                a_aff = max(a_aff, float(np.quantile(np.concatenate(per), cfg.aff_quantile)))
            sigma = float(np.clip((1.0 - a_aff) ** 3, 0.0, 1.0))
            # corrector: −λ∘λ − (W⁻ᵀΔs_a)∘(WΔz_a) + σμe
            ds_c = [kern.corrector_target(sc.lam, st, zt, sigma * mu)
                    for sc, st, zt in zip(scal, aff.dS_scaled, aff.dY_scaled)]
            ds_c_in = -lam_in ** 2 - aff.ds_in_scaled * aff.dy_in_scaled + sigma * mu
            dr = newton.direction(ds_c, ds_c_in)
            a_max = newton.step_length(dr)
            lo, hi = cfg.beta[0] * sigma * mu, cfg.beta[1] * sigma * mu
            for _ in range(n_try):
                # Gondzio's centrality correctors: the few blocks that stop the step short
                # are pushed back toward the central path, on the same factor
                if a_max >= 1.0:
                    break
                a_try = min(1.0, a_max + cfg.aspire)
                corr = [kern.centrality_correction(sc.lam, st, zt, a_try, lo, hi, pairs(g.p))
                        for g, sc, st, zt in zip(groups, scal, dr.dS_scaled, dr.dY_scaled)]
                c_in = np.zeros(0)
                if Ain is not None:     # the linear rows: the same rule on scalars
                    v = (lam_in + a_try * dr.ds_in_scaled) * (lam_in + a_try * dr.dy_in_scaled)
                    c_in = np.where(v < lo, lo - v, np.where(v > hi, np.maximum(hi - v, -hi), 0.0))
                if not any(c.any() for c in corr) and not c_in.any():
                    break
                ds_try = [a + b for a, b in zip(ds_c, corr)]
                ds_try_in = ds_c_in + c_in if len(c_in) else ds_c_in
                cand = newton.direction(ds_try, ds_try_in)
                a_new = newton.step_length(cand)
                if a_new < a_max + cfg.gain * (a_try - a_max):
                    break
                ds_c, ds_c_in, a_max = ds_try, ds_try_in, a_new
                dr = cand
                n_corr += 1
            alpha = min(1.0, cfg.step * a_max)
            if cfg.verbose:
                print(f"    a_aff {a_aff:.3f} sigma {sigma:.3e} alpha {alpha:.3f} mu {mu:.2e}")
            d = d + alpha * dr.dd
            # in place: ΔS, ΔY are exactly symmetric (written so by the kernels), and so are S, Y
            for s, ds, y, dy in zip(S, dr.dS, Y, dr.dY):
                ds *= alpha
                s += ds
                dy *= alpha
                y += dy
            if Ain is not None:
                s_in = s_in + alpha * dr.ds_in
                y_in = y_in + alpha * dr.dy_in
        x = x_ref + d
        t1 = time.perf_counter()
        if status != "solved":
            last = history[-1] if history else (np.inf,) * 3
            raise SolverError(f"ipm did not solve the step problem: {status} after {it} iterations "
                              f"(primal {last[0]:.1e}, dual {last[1]:.1e}, gap {last[2]:.1e}; "
                              f"{problem.m} blocks, {N} unknowns); use clarabel")
        return StepResult(x=x, objective=problem.objective(x), status="solved", backend=self.name,
                          certificate=certify(problem, x, cfg.cert_tol),
                          build_s=0.0, solve_s=t1 - t0, iterations=it,
                          warm=WarmStart(x=x.copy(), R=lower_rotations(problem)),
                          info=IPMInfo(residuals=history[-1], correctors=n_corr, state=state_out,
                                       state_start=state is not None,
                                       factor=lu.spd.backend if lu is not None else None))
