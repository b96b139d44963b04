"""Exact active-set backend: solve the StepProblem with the LMIs of the blocks that matter only.

In a bsi-ICP round most tets are strictly inside their bounds: dropping their LMIs does not
change the minimizer. The solver therefore

1. solves the relaxation that keeps the LMIs of a working set S of blocks (an exact conic solve
   on |S| blocks instead of m, by the structured interior point of :mod:`.ipm`, clarabel where
   that fails; with S empty an equality-constrained QP);
2. re-fits the extra unknowns e (the bsi scale s, per-tet γ_j) with the map U fixed: for fixed
   A_j the bounds σmax(A_j) ≤ Γ_j(x) and λmin(sym R_jᵀA_j) ≥ γ_j(x) are *linear* in e, so this
   is a small LP/QP over all m blocks;
3. measures every block at the result; the bounds that are violated (beyond ``cert_tol``,
   relative) or come within ``near`` of their limit join S, and the loop repeats. The next
   relaxation starts at an interior iterate of the last one (``ipm``'s ``state_gap``), unless
   a bound is violated by more than ``state_viol`` (relative).

S holds bounds, not tets: a tet's upper LMI (6×6, σmax ≤ Γ) and its lower LMI (3×3,
λmin(sym RᵀA) ≥ γ) join separately. With k > 1 the two rarely bind at once (σmax/σmin would
have to reach k²), so a tet pressing on one bound does not bring the other's LMI along.

When step 3 finds no violator the point is feasible for the full problem. It is also optimal:
when the objective does not involve the re-fitted extras (bsi, bcd), its value equals that of
the relaxation, which is a lower bound of the full problem. When it does (lscm's Γ_j, γ_j,
eqc's τ), the loop keeps adding blocks until the relaxation itself is feasible, which again
makes it optimal. The blocks within ``seed_slack`` (relative) of their bound at the solution
are returned in ``warm.working`` (:class:`.base.WorkingSet`, ``(2, m)`` bool: upper, lower) and
seed the next round's working set.

The returned point is certified from x (``problem.residuals``); bounds are tightened by a
relative ``margin`` in the sub-solves so that the inner solver's tolerance cannot leave a
block outside its bound.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..step import Bound, StepProblem, StepResult, certify
from .base import SolveInfo, WarmStart, WorkingSet, as_warm, settings_of
from .ipm_start import lower_rotations, mean_turn


def block_slack(problem: StepProblem, x: np.ndarray, measures: dict | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Relative slack of every block's upper and lower bound at x, ``(m,)`` each (+inf where a
    block has no such bound; negative = violated). Upper: (Γ − σmax)/max(|Γ|,1); lower:
    (λmin(sym RᵀA) − γ)/max(|γ|,1), and −inf where det A ≤ 0."""
    m = problem.m
    up = np.full(m, np.inf)
    lo = np.full(m, np.inf)
    meas = measures if measures is not None else problem.block_measures(x)
    gu, gl = problem.bound_gaps(x, meas)
    if gu is not None:
        up[problem.upper.idx] = gu / np.maximum(np.abs(problem.upper.values(x)), 1.0)
    if gl is not None:
        idx = problem.lower.idx
        s = gl / np.maximum(np.abs(problem.lower.values(x)), 1.0)
        s[meas["det"] <= 0] = -np.inf
        lo[idx] = s
    return up, lo


def _has_bounds(problem: StepProblem) -> np.ndarray:
    """``(2, m)`` bool: which blocks have an upper (row 0) and a lower (row 1) bound."""
    has = np.zeros((2, problem.m), dtype=bool)
    for r, b in enumerate((problem.upper, problem.lower)):
        if b is not None:
            has[r, b.idx] = True
    return has


def _as_pair(mask, m: int) -> np.ndarray:
    """A working-set mask as ``(2, m)`` (a per-tet ``(m,)`` mask applies to both bounds)."""
    mask = np.asarray(mask, dtype=bool)
    return np.broadcast_to(mask, (2, m)).copy() if mask.shape == (m,) else mask.copy()


def _interval_qp(p: float, q: float, g: np.ndarray, h: np.ndarray, e0: float) -> float | None:
    """argmin ½ p e² + q e subject to g e ≤ h (``g, h (r,)``), p ≥ 0, in closed form: the
    unconstrained minimizer clipped to the feasible interval [lo, hi]; with p = q = 0 the
    interval's midpoint (as far from every bound as it can be, like the interior point's
    answer), or ``e0`` clipped to a half-line. None when the interval is empty, or the minimum
    is unbounded."""
    pos, neg, zero = g > 0, g < 0, g == 0
    if np.any(h[zero] < 0):
        return None
    hi = float(np.min(h[pos] / g[pos])) if pos.any() else np.inf
    lo = float(np.max(h[neg] / g[neg])) if neg.any() else -np.inf
    if lo > hi:
        return None
    if p > 0:
        e = -q / p
    elif q != 0:
        e = lo if q > 0 else hi
    elif np.isfinite(lo) and np.isfinite(hi):
        e = 0.5 * (lo + hi)
    else:
        e = e0
    e = float(np.clip(e, lo, hi))
    return e if np.isfinite(e) else None


def restrict(b: Bound | None, keep: np.ndarray, factor: float) -> Bound | None:
    """The bound on the blocks of ``keep`` (bool over all blocks), scaled by ``factor``."""
    if b is None:
        return None
    sel = keep[b.idx]
    return Bound(b.idx[sel], sp.csr_matrix(b.G[sel] * factor), b.g0[sel] * factor)


@dataclass(frozen=True)
class ActiveSettings:
    """Settings of :class:`ActiveSetSolver`.

    ``inner``: the backend of the relaxations ("ipm" or "clarabel"; :func:`~bsi_icp.sv.solvers.get_solver`
    builds any other by name), with ``inner_options`` (its settings' fields by name, as pairs).
    ``margin``: relative tightening of the bounds in the relaxations; ``near``: a bound within
    this relative slack joins the working set; ``cert_tol``: the certificate's relative
    residual; ``max_outer``: relaxations per solve; ``grow``: the fraction of the blocks added
    besides the violated and near ones (the next-closest bounds); ``seed_slack`` and
    ``seed_band``: the slacks below which a bound is returned as tight, and in the seed band;
    ``full_frac``: a working set above this fraction of one bound's blocks becomes every block
    of both (the inner solve costs about the same, and a second relaxation is saved);
    ``cold_turn``: rotations that turned by more than this (mean, radians) since the warm
    iterate's round start the first relaxation from further inside; ``state_viol``: a
    relaxation whose minimizer violates a bound by more than this (relative) hands the next one
    its minimizer, not its interior iterate; ``resolve_tol``: the certificate's relative
    residual for the full problem, solved when the working set's result fails its own.
    """

    inner: str = "ipm"
    inner_options: tuple = ()
    margin: float = 1e-7
    near: float = 1e-3
    cert_tol: float = 1e-9
    max_outer: int = 30
    grow: float = 0.02
    seed_slack: float = 1e-2
    full_frac: float = 0.5
    seed_band: float = 5e-2
    cold_turn: float = 0.3
    state_viol: float = 0.2
    resolve_tol: float = 1e-7


@dataclass
class ActiveInfo(SolveInfo):
    """``active``: bounds in the final working set; ``blocks``: bounds of the problem;
    ``solves``: relaxations solved; ``fallbacks``: inner solves handed to clarabel (over the
    solver's life); ``tight``: bounds within ``seed_slack`` at the solution; ``full_resolve``:
    the working-set result failed its certificate and the full problem was solved."""

    active: int = 0
    blocks: int = 0
    solves: int = 0
    fallbacks: int = 0
    tight: int = 0
    full_resolve: bool = False


class _WholeProblem:
    """``solve(problem, warm)`` by an ActiveSetSolver's inner solver (clarabel where it fails)."""

    def __init__(self, outer: "ActiveSetSolver"):
        self.outer, self.name = outer, f"{outer.name}:phase1"

    def solve(self, p: StepProblem, warm=None) -> StepResult:
        return self.outer._inner_solve(p, warm)


class ActiveSetSolver:
    """``solve(problem, warm=None) -> StepResult``, exact, through a working set of blocks."""

    name = "active"

    def __init__(self, settings: ActiveSettings | None = None, inner_solver=None, **overrides):
        """``inner_solver``: the relaxations' backend as an object (default: built from
        ``settings.inner``); further keywords: fields of :class:`ActiveSettings`, and those it
        does not have go to the inner backend."""
        from ...errors import ConfigError
        from .clarabel import ClarabelSolver
        from .ipm import IPMSolver

        known = set(ActiveSettings.__dataclass_fields__)
        inner_opts = {k: v for k, v in overrides.items() if k not in known}
        named = {k: v for k, v in overrides.items() if k in known}
        if inner_opts:  # the inner backend's settings by name
            named["inner_options"] = tuple(sorted(inner_opts.items()))
        self.settings = cfg = settings_of(ActiveSettings, settings, named)
        inner = inner_solver
        if inner is None:
            kinds = {"ipm": IPMSolver, "clarabel": ClarabelSolver}
            if cfg.inner not in kinds:
                raise ConfigError(f"active: inner backend {cfg.inner!r}: ActiveSetSolver builds ipm or clarabel; "
                                  "pass another as an object (get_solver('active:NAME') does)")
            inner = kinds[cfg.inner](**dict(cfg.inner_options))
        self.inner = inner
        # the structured interior point cannot take general equalities and may stall on a
        # degenerate round: clarabel then solves that relaxation (counted in info.fallbacks)
        self._fallback = ClarabelSolver() if inner.name != "clarabel" else None
        self.fallbacks = 0
        self._exact = None

    @property
    def exact(self):
        """Clarabel, which Algorithm 2 asks when a result fails its certificate (with tighter
        tolerances when it is the inner backend already)."""
        if self._exact is None:
            self._exact = self._fallback if self._fallback is not None else self.inner.exact
        return self._exact

    # ------------------------------------------------------------------ pieces
    def _relaxation(self, p: StepProblem, keep: np.ndarray) -> StepProblem:
        margin = self.settings.margin
        return dataclasses.replace(p, upper=restrict(p.upper, keep[0], 1.0 - margin),
                                   lower=restrict(p.lower, keep[1], 1.0 + margin))

    def _extras(self, p: StepProblem) -> np.ndarray:
        """Columns of x outside U that some bound depends on."""
        U = p.names.get("U", slice(0, 0))
        cols = set()
        for b in (p.upper, p.lower):
            if b is not None:
                cols.update(np.unique(sp.csr_matrix(b.G).indices).tolist())
        return np.array(sorted(c for c in cols if not (U.start <= c < U.stop)), dtype=np.int64)

    def _refit(self, p: StepProblem, x: np.ndarray, ecols: np.ndarray, meas: dict) -> np.ndarray | None:
        """Best extras for the map of x, whose block measures are ``meas``: the bounds are
        linear in them once A is fixed. Returns the new x, or None when no choice of the
        extras satisfies every block."""
        if len(ecols) == 0:
            return x
        import clarabel

        fixed = x.copy()
        fixed[ecols] = 0.0
        rows, rhs = [], []
        shrink_up, grow_lo = 1.0 - self.settings.margin, 1.0 + self.settings.margin
        if p.upper is not None and len(p.upper.idx):
            Ge = sp.csr_matrix(p.upper.G)[:, ecols] * shrink_up
            base = (p.upper.G @ fixed + p.upper.g0) * shrink_up
            rows.append(-Ge)                     # Γ(e) ≥ σmax  ⇔  −Ge e ≤ base − σmax
            rhs.append(base - meas["smax"])
        if p.lower is not None and len(p.lower.idx):
            Ge = sp.csr_matrix(p.lower.G)[:, ecols] * grow_lo
            base = (p.lower.G @ fixed + p.lower.g0) * grow_lo
            rows.append(Ge)                      # γ(e) ≤ λmin  ⇔  Ge e ≤ λmin − base
            rhs.append(meas["lmin"] - base)
        if p.Ain is not None and p.Ain.shape[0]:
            Ae = sp.csr_matrix(p.Ain)[:, ecols]
            used = np.diff(Ae.indptr) > 0
            rows.append(Ae[used])
            rhs.append((p.bin - p.Ain @ fixed)[used])
        G = sp.vstack(rows).tocsc()
        h = np.concatenate(rhs)
        P = sp.csr_matrix(p.P)
        Pee = sp.triu(P[ecols][:, ecols]).tocsc()
        qe = p.q[ecols] + P[ecols] @ fixed
        out = fixed.copy()
        if len(ecols) == 1:   # one extra (bsi's scale s): an interval, and a 1-D quadratic on it
            e = _interval_qp(float(Pee.sum()), float(qe[0]), G.toarray().ravel(), h, float(x[ecols[0]]))
            if e is None:
                return None
            out[ecols] = e
            return out
        st = clarabel.DefaultSettings()
        st.verbose = False
        sol = clarabel.DefaultSolver(Pee, qe, G, h, [clarabel.NonnegativeConeT(G.shape[0])], st).solve()
        if str(sol.status) not in ("Solved", "AlmostSolved"):
            return None
        out[ecols] = np.asarray(sol.x)
        return out

    @staticmethod
    def _qp_ok(p: StepProblem, ecols: np.ndarray) -> bool:
        """True when the objective does not couple U with the extras (so the extras, fixed by
        inequalities only, can be re-fitted afterwards) and no inequality involves U."""
        if len(ecols) == 0 and (p.Ain is None or not p.Ain.shape[0]):
            return True
        P = sp.csr_matrix(p.P)
        U = p.names.get("U", slice(0, 0))
        if len(ecols) and abs(P[U][:, ecols]).sum() > 0:
            return False
        if p.Ain is not None and p.Ain.shape[0] and abs(sp.csr_matrix(p.Ain)[:, U]).sum() > 0:
            return False
        return True

    @property
    def phase1(self):
        """The solver for phase-I problems (min t over relaxed bounds): every block matters
        there, so the working set only adds solves; the inner solver takes the whole problem."""
        return _WholeProblem(self)

    def _inner_solve(self, p: StepProblem, warm: WarmStart | None) -> StepResult:
        from ...errors import SolverError

        try:
            return self.inner.solve(p, warm=warm)
        except SolverError:
            if self._fallback is None:
                raise
            self.fallbacks += 1
            return self._fallback.solve(p, warm=warm)

    # -------------------------------------------------------------------- solve
    def solve(self, problem: StepProblem, warm: WarmStart | None = None) -> StepResult:
        cfg = self.settings
        t0 = time.perf_counter()
        warm = as_warm(warm)
        m = problem.m
        has = _has_bounds(problem)          # (2, m): upper and lower bounds that exist
        keep = np.zeros((2, m), dtype=bool)
        # seed: the bounds that were close to their limit at the previous solution (in its own
        # problem), and those close to it at the warm x in this one. Not the previous working
        # set: it only grows, and once the bounds loosen (k rises between ICP iterations) most
        # of it is slack; a solve on |S| blocks costs about |S|/m of a full one.
        ws = warm.working
        if ws is not None and ws.m == m:
            tight = _as_pair(ws.tight, m)
            # a wider band when some block was tight: one relaxation instead of two; none when
            # none was: one sparse solve then
            keep |= _as_pair(ws.band, m) if tight.any() else tight
        x_prev = warm.x_for(problem)
        if x_prev is not None:
            keep |= np.stack(block_slack(problem, x_prev)) < cfg.near
        keep &= has
        ecols = self._extras(problem)
        # whether the blocks A_j leave the extras out, so that x and its re-fit share their measures
        blocks_of_u = len(ecols) == 0 or not np.isin(sp.csr_matrix(problem.J).indices, ecols).any()
        iters, solves, x, meas = 0, 0, None, None
        tol = cfg.cert_tol
        # the first relaxation starts from the round's warm iterate, from further inside when
        # the rotations turned far since its round; one that follows the unconstrained QP
        # starts from the warm iterate too, with the cold start's floor; later ones from the
        # previous relaxation's minimizer
        x0 = x_prev
        inner_warm = WarmStart(x=x_prev) if x_prev is not None else None
        if inner_warm is not None and mean_turn(problem, warm.R) > cfg.cold_turn:
            inner_warm.start_shift = 0.5
        if inner_warm is not None and warm.start_shift is not None:   # the caller's floor wins
            inner_warm.start_shift = warm.start_shift
        for outer in range(cfg.max_outer):
            # a bound kept on more than full_frac of its blocks: the relaxation becomes the full
            # problem (the factor then has the full pattern, and the other bound's LMIs cost less
            # than the second relaxation they would save)
            if np.any(keep.sum(axis=1) > cfg.full_frac * has.sum(axis=1)):
                keep = has.copy()
            full = np.array_equal(keep, has)
            if not keep.any() and self._qp_ok(problem, ecols):
                from .direct import qp_minimizer

                x = qp_minimizer(problem)  # no block kept: an equality-constrained QP in U
                # the next relaxation starts from the round's warm iterate (feasible), not from
                # this QP minimizer (which violates the blocks that will be added)
                inner_warm = WarmStart(x=x0, start_shift=0.5) if x0 is not None else None
            else:
                # a relaxation that may be followed by another keeps an interior iterate, and the
                # next one starts there with the blocks it adds (``ipm``'s ``state_gap``)
                w = (inner_warm or WarmStart()).replace(keep_state=not full)
                res = self._inner_solve(self._relaxation(problem, keep), w)
                iters += res.iterations
                x = res.x
                inner_warm = WarmStart(x=x, state=getattr(res.info, "state", None))
            solves += 1
            if full:
                break
            scale = 1e-9 * max(1.0, abs(problem.objective(x)))
            meas = problem.block_measures(x)   # measured once for x and (blocks_of_u) its re-fit
            xr = self._refit(problem, x, ecols, meas)
            if xr is not None:
                meas_r = meas if blocks_of_u else problem.block_measures(xr)
                up, lo = block_slack(problem, xr, meas_r)
                viol = (up < -tol) | (lo < -tol)
                if not viol.any() and problem.objective(xr) <= problem.objective(x) + scale:
                    x, meas = xr, meas_r  # feasible, with the relaxation's (lower-bound) objective: optimal
                    break
            slack = np.stack(block_slack(problem, x, meas))      # (2, m), +inf where no bound
            viol = slack < -tol
            if not viol.any():
                break  # the relaxation's own minimizer is feasible: optimal
            if inner_warm is not None and -float(slack.min()) > cfg.state_viol:
                # far outside a bound, the iterate is a worse start than the minimizer
                inner_warm.state = None
            add = (viol | (slack < cfg.near)) & ~keep
            rest = np.where(keep | add, np.inf, slack).ravel()
            extra = int(cfg.grow * m)
            if extra:  # also take the next-closest bounds, so that the loop ends in a few solves
                order = np.argsort(rest)[:extra]
                add.ravel()[order[rest[order] < 0.05]] = True
            if not add.any():
                add = has & ~keep
            keep |= add
        if meas is None or full:   # measured in the loop, unless the last relaxation was the full problem
            meas = problem.block_measures(x)
        cert = certify(problem, x, cfg.cert_tol, meas)
        full_resolve = not cert.certified
        if full_resolve:
            # the relaxation with every block is the full problem: solve it as is
            res = self._inner_solve(problem, None)
            solves += 1
            x = res.x
            meas = problem.block_measures(x)
            cert = certify(problem, x, cfg.resolve_tol, meas)
            keep = has.copy()
        slack = np.stack(block_slack(problem, x, meas))
        tight = slack < cfg.seed_slack
        band = slack < cfg.seed_band
        t1 = time.perf_counter()
        return StepResult(x=x, objective=problem.objective(x), status="solved", backend=self.name,
                          certificate=cert, build_s=0.0, solve_s=t1 - t0, iterations=iters,
                          warm=WarmStart(x=x.copy(), R=lower_rotations(problem),
                                         working=WorkingSet(m=m, active=keep.copy(), tight=tight, band=band)),
                          info=ActiveInfo(active=int(keep.sum()), blocks=int(has.sum()), solves=solves,
                                          fallbacks=self.fallbacks, tight=int(tight.sum()),
                                          full_resolve=full_resolve))
