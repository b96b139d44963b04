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
are returned in ``info['warm']`` (``(2, m)`` bool: upper, lower) and seed the next round's
working set.

The returned point is certified from x (``problem.residuals``); bounds are tightened by a
relative ``margin`` in the sub-solves so that the inner solver's tolerance cannot leave a
block outside its bound.
"""

from __future__ import annotations

import time

import numpy as np
import scipy.sparse as sp

from ..step import Bound, StepProblem, StepResult
from .ipm import lower_rotations, mean_turn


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


def _restrict(b: Bound | None, keep: np.ndarray, factor: float) -> Bound | None:
    """The bound on the blocks of ``keep`` (bool over all blocks), scaled by ``factor``."""
    if b is None:
        return None
    sel = keep[b.idx]
    return Bound(b.idx[sel], sp.csr_matrix(b.G[sel] * factor), b.g0[sel] * factor)


class _WholeProblem:
    """``solve(problem, warm)`` by an ActiveSetSolver's inner solver (clarabel where it fails)."""

    def __init__(self, outer: "ActiveSetSolver"):
        self.outer, self.name = outer, f"{outer.name}:phase1"

    def solve(self, p: StepProblem, warm=None) -> StepResult:
        return self.outer._inner_solve(p, warm)


class ActiveSetSolver:
    """``solve(problem, warm=None) -> StepResult``, exact, through a working set of blocks."""

    name = "active"

    def __init__(self, inner: str = "ipm", margin: float = 1e-7, near: float = 1e-3,
                 cert_tol: float = 1e-9, max_outer: int = 30, grow: float = 0.02, seed_slack: float = 1e-2,
                 full_frac: float = 0.5, seed_band: float = 5e-2, cold_turn: float = 0.3, state_viol: float = 0.2,
                 **inner_options):
        from . import get_solver

        self.inner = get_solver(inner, **inner_options)
        # the structured interior point cannot take general equalities and may stall on a
        # degenerate round: clarabel then solves that relaxation (counted in info['fallbacks'])
        self.exact = get_solver("clarabel") if inner != "clarabel" else None
        self.fallbacks = 0
        self.margin, self.near, self.cert_tol = margin, near, cert_tol
        self.max_outer, self.grow, self.seed_slack = max_outer, grow, seed_slack
        self.seed_band, self.cold_turn, self.state_viol = seed_band, cold_turn, state_viol
        # a working set above this fraction of the blocks of one bound becomes every block of
        # both: the inner solve costs about the same (the factor is over every vertex either
        # way), and a second relaxation for the violators left out is saved
        self.full_frac = full_frac

    # ------------------------------------------------------------------ pieces
    def _relaxation(self, p: StepProblem, keep: np.ndarray) -> StepProblem:
        import dataclasses

        return dataclasses.replace(p, upper=_restrict(p.upper, keep[0], 1.0 - self.margin),
                                   lower=_restrict(p.lower, keep[1], 1.0 + self.margin))

    def _extras(self, p: StepProblem) -> np.ndarray:
        """Columns of x outside U that some bound depends on."""
        U = p.names.get("U", slice(0, 0))
        cols = set()
        for b in (p.upper, p.lower):
            if b is not None:
                cols.update(np.unique(sp.csr_matrix(b.G).indices).tolist())
        return np.array(sorted(c for c in cols if not (U.start <= c < U.stop)), dtype=np.int64)

    def _refit(self, p: StepProblem, x: np.ndarray, ecols: np.ndarray) -> np.ndarray | None:
        """Best extras for the map of x: the bounds are linear in them once A is fixed.
        Returns the new x, or None when no choice of the extras satisfies every block."""
        if len(ecols) == 0:
            return x
        import clarabel

        meas = p.block_measures(x)
        fixed = x.copy()
        fixed[ecols] = 0.0
        rows, rhs = [], []
        shrink_up, grow_lo = 1.0 - self.margin, 1.0 + self.margin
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
        st = clarabel.DefaultSettings()
        st.verbose = False
        sol = clarabel.DefaultSolver(Pee, qe, G, h, [clarabel.NonnegativeConeT(G.shape[0])], st).solve()
        if str(sol.status) not in ("Solved", "AlmostSolved"):
            return None
        out = fixed.copy()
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

    def _inner_solve(self, p: StepProblem, warm):
        from ...errors import SolverError

        try:
            return self.inner.solve(p, warm=warm)
        except SolverError:
            if self.exact is None:
                raise
            self.fallbacks += 1
            return self.exact.solve(p, warm=warm)

    # -------------------------------------------------------------------- solve
    def solve(self, problem: StepProblem, warm=None) -> StepResult:
        t0 = time.perf_counter()
        m = problem.m
        has = _has_bounds(problem)          # (2, m): upper and lower bounds that exist
        keep = np.zeros((2, m), dtype=bool)
        # seed: the bounds that were close to their limit at the previous solution (in its own
        # problem), and those close to it at the warm x in this one. Not the previous working
        # set: it only grows, and once the bounds loosen (k rises between ICP iterations) most
        # of it is slack; a solve on |S| blocks costs about |S|/m of a full one.
        if isinstance(warm, dict) and warm.get("m") == m:
            tight = _as_pair(warm.get("tight", warm.get("active", keep)), m)
            # a wider band when some block was tight: one relaxation instead of two on the warm
            # bench rounds; none when none was: one sparse solve then
            keep |= _as_pair(warm.get("band", tight), m) if tight.any() else tight
        if isinstance(warm, dict) and "x" in warm and len(warm["x"]) == problem.N:
            keep |= np.stack(block_slack(problem, warm["x"])) < self.near
        keep &= has
        ecols = self._extras(problem)
        iters, solves, x = 0, 0, None
        tol = self.cert_tol
        x_prev = warm["x"] if isinstance(warm, dict) and len(warm.get("x", ())) == problem.N else None
        # the first relaxation starts from the round's warm iterate, from further inside when
        # the rotations turned far since its round; one that follows the unconstrained QP
        # starts from the warm iterate too, with the cold start's floor; later ones from the
        # previous relaxation's minimizer
        x0 = x_prev
        inner_warm = {"x": x_prev} if x_prev is not None else None
        if inner_warm is not None and mean_turn(problem, warm.get("R")) > self.cold_turn:
            inner_warm["start_shift"] = 0.5
        for outer in range(self.max_outer):
            # a bound kept on more than full_frac of its blocks: the relaxation becomes the full
            # problem (the factor then has the full pattern, and the other bound's LMIs cost less
            # than the second relaxation they would save; docs/solver.md, "Working set")
            if np.any(keep.sum(axis=1) > self.full_frac * has.sum(axis=1)):
                keep = has.copy()
            full = np.array_equal(keep, has)
            if not keep.any() and self._qp_ok(problem, ecols):
                from .direct import qp_minimizer

                x = qp_minimizer(problem)  # no block kept: an equality-constrained QP in U
                # the next relaxation starts from the round's warm iterate (feasible), not from
                # this QP minimizer (which violates the blocks that will be added): fewer
                # iterations
                inner_warm = {"x": x0, "start_shift": 0.5} if x0 is not None else None
            else:
                # a relaxation that may be followed by another keeps an interior iterate, and the
                # next one starts there with the blocks it adds (``ipm``'s ``state_gap``), in
                # about half the iterations of a start from the minimizer
                w = dict(inner_warm or {}, keep_state=not full)
                res = self._inner_solve(self._relaxation(problem, keep), w)
                iters += res.iterations
                x = res.x
                inner_warm = {"x": x}
                if res.info.get("state") is not None:
                    inner_warm["state"] = res.info["state"]
            solves += 1
            x_prev = x
            if full:
                break
            scale = 1e-9 * max(1.0, abs(problem.objective(x)))
            xr = self._refit(problem, x, ecols)
            if xr is not None:
                up, lo = block_slack(problem, xr)
                viol = (up < -tol) | (lo < -tol)
                if not viol.any() and problem.objective(xr) <= problem.objective(x) + scale:
                    x = xr  # feasible, with the relaxation's (lower-bound) objective: optimal
                    break
            slack = np.stack(block_slack(problem, x))      # (2, m), +inf where no bound
            viol = slack < -tol
            if not viol.any():
                break  # the relaxation's own minimizer is feasible: optimal
            if inner_warm is not None and -float(slack.min()) > self.state_viol:
                # far outside a bound (relative violation above ``state_viol``), the iterate is a
                # worse start than the minimizer; the teeth registrations' second relaxations
                # start well inside that threshold
                inner_warm.pop("state", None)
            add = (viol | (slack < self.near)) & ~keep
            rest = np.where(keep | add, np.inf, slack).ravel()
            extra = int(self.grow * m)
            if extra:  # also take the next-closest bounds, so that the loop ends in a few solves
                order = np.argsort(rest)[:extra]
                add.ravel()[order[rest[order] < 0.05]] = True
            if not add.any():
                add = has & ~keep
            keep |= add
        meas = problem.block_measures(x)
        r = problem.residuals(x, meas)
        worst = max(r["eq"], r["ineq"], r["upper"], r["lower"], r["sigma_lower"])
        certified = worst <= self.cert_tol and r["min_det"] > 0
        if not certified:
            # the relaxation with every block is the full problem: solve it as is
            res = self._inner_solve(problem, None)
            solves += 1
            x = res.x
            meas = problem.block_measures(x)
            r = problem.residuals(x, meas)
            worst = max(r["eq"], r["ineq"], r["upper"], r["lower"], r["sigma_lower"])
            certified = worst <= 1e-7 and r["min_det"] > 0
            keep = has.copy()
        slack = np.stack(block_slack(problem, x, meas))
        tight = slack < self.seed_slack
        band = slack < self.seed_band
        t1 = time.perf_counter()
        return StepResult(x=x, objective=problem.objective(x), status="solved", backend=self.name,
                          build_s=0.0, solve_s=t1 - t0, iterations=iters,
                          info={"worst_violation": worst, "min_det": r["min_det"], "certified": bool(certified),
                                "active": int(keep.sum()), "blocks": int(has.sum()), "solves": solves,
                                "fallbacks": self.fallbacks,
                                "tight": int(tight.sum()),
                                "warm": {"m": m, "active": keep.copy(), "tight": tight, "band": band,
                                         "x": x.copy(), "R": lower_rotations(problem)}})
