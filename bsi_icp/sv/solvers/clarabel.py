"""Exact interior-point backend: a StepProblem assembled directly for ``clarabel.DefaultSolver``.

Clarabel solves  min ½xᵀPx + qᵀx  s.t.  A x + s = b,  s ∈ K.  Each LMI M(x) ⪰ 0 becomes
s = svec(M(x)) ∈ PSDTriangleConeT, where svec stacks the upper triangle column by column with
off-diagonal entries scaled by √2. With M(x) = C z(x) for the block's coefficient tensor C
(:mod:`bsi_icp.sv.sets`) and z = [vec(A_j); bound_j] affine in x, the rows are
A = −svec(C) Z and b = svec(C) z0, assembled for all blocks at once as one sparse
block-diagonal product (no Python loop over blocks).
"""

from __future__ import annotations

import time
import warnings
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ...errors import InfeasibleError, SolverError
from .. import sets
from ..step import Bound, StepProblem, StepResult, certify
from .base import SolveInfo, WarmStart, as_warm, settings_of


def svec_index(n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rows, columns and √2 scales of Clarabel's triangle order for an n×n matrix."""
    rows, cols = [], []
    for j in range(n):
        for i in range(j + 1):
            rows.append(i)
            cols.append(j)
    rows, cols = np.array(rows), np.array(cols)
    return rows, cols, np.where(rows == cols, 1.0, np.sqrt(2.0))


def _stacked(problem: StepProblem, bound: Bound) -> tuple[sp.csr_matrix, np.ndarray]:
    """Z (k(d²+1), N) and z0 with z = Z x + z0 = [vec A_i; b_i] for the bounded blocks."""
    d2 = problem.d * problem.d
    k = len(bound.idx)
    m = problem.m
    full = sp.vstack([problem.J, bound.G]).tocsr()
    order = np.empty((k, d2 + 1), dtype=np.int64)
    order[:, :d2] = d2 * bound.idx[:, None] + np.arange(d2)
    order[:, d2] = d2 * m + np.arange(k)
    order = order.ravel()
    j0 = problem.j0 if problem.j0 is not None else np.zeros(d2 * m)
    z0 = np.r_[j0, bound.g0][order]
    return full[order], z0


def _block_diag(C: np.ndarray) -> sp.csr_matrix:
    """Block-diagonal sparse matrix of ``C (k, r, c)`` without a Python loop."""
    k, r, c = C.shape
    i, a, b = np.meshgrid(np.arange(k), np.arange(r), np.arange(c), indexing="ij")
    vals = C.ravel()
    keep = vals != 0
    return sp.csr_matrix((vals[keep], ((r * i + a).ravel()[keep], (c * i + b).ravel()[keep])),
                         shape=(k * r, k * c))


def lmi_rows(problem: StepProblem) -> tuple[list, list, list]:
    """(A blocks, b blocks, cone sizes) for the upper then the lower LMIs of ``problem``."""
    d = problem.d
    A_blocks, b_blocks, cones = [], [], []
    if problem.upper is not None and len(problem.upper.idx):
        r, c, s = svec_index(2 * d)
        Ct = sets.upper_lmi_coefficients(d)[r, c] * s[:, None]  # (t, d²+1)
        k = len(problem.upper.idx)
        Z, z0 = _stacked(problem, problem.upper)
        Bd = _block_diag(np.broadcast_to(Ct, (k,) + Ct.shape))
        A_blocks.append(-(Bd @ Z))
        b_blocks.append(Bd @ z0)
        cones.append((2 * d, k))
    if problem.lower is not None and len(problem.lower.idx):
        r, c, s = svec_index(d)
        R = problem.rotations()[problem.lower.idx]
        Ct = sets.lower_lmi_coefficients(R)[:, r, c, :] * s[None, :, None]  # (k, t, d²+1)
        Z, z0 = _stacked(problem, problem.lower)
        Bd = _block_diag(Ct)
        A_blocks.append(-(Bd @ Z))
        b_blocks.append(Bd @ z0)
        cones.append((d, len(problem.lower.idx)))
    return A_blocks, b_blocks, cones


def reference_point(problem: StepProblem, warm: WarmStart | None = None) -> np.ndarray | None:
    """A point near the solution to shift the problem to: the warm start's x, or None."""
    return warm.x_for(problem) if warm is not None else None


@dataclass(frozen=True)
class ClarabelSettings:
    """Settings of :class:`ClarabelSolver`.

    ``tol``: Clarabel's gap and feasibility tolerances (status Solved). ``max_iter``: its
    iteration limit. ``almost_tol``: Clarabel's reduced tolerances (its defaults are 5e-5 /
    1e-4); AlmostSolved is accepted when they and the violation measured from x are ≤ this
    (status ``almost_solved``, with a warning); 0 rejects it. ``cert_tol``: the relative residual
    the certificate allows (Clarabel does not tighten the bounds, so its x may leave about its
    ``tol``). ``options``: further ``clarabel.DefaultSettings`` fields by name.
    """

    verbose: bool = False
    tol: float = 1e-8
    max_iter: int = 200
    almost_tol: float = 1e-6
    cert_tol: float = 1e-7
    options: tuple = ()


@dataclass
class ClarabelInfo(SolveInfo):
    """``gap``: relative primal-dual gap; ``clarabel_status``: Clarabel's own status."""

    gap: float = float("nan")
    clarabel_status: str = ""


class ClarabelSolver:
    """``solve(problem, warm=None) -> StepResult`` with Clarabel's interior point method.

    Degenerate step problems (e.g. lscm, whose optimum makes eigenvalues of sym(R_jᵀA_j) and
    singular values coalesce, so strict complementarity fails) can stall with a relative gap of
    ~1e-7 and end AlmostSolved; that is accepted only under ``almost_tol``
    (:class:`ClarabelSettings`).
    """

    name = "clarabel"

    def __init__(self, settings: ClarabelSettings | None = None, **overrides):
        known = {f for f in ClarabelSettings.__dataclass_fields__}
        extra = {k: v for k, v in overrides.items() if k not in known}
        named = {k: v for k, v in overrides.items() if k in known}
        if extra:  # Clarabel's own settings by name (as DefaultSettings fields)
            named["options"] = tuple(sorted(extra.items()))
        self.settings = settings_of(ClarabelSettings, settings, named)
        self._exact = None

    @property
    def exact(self) -> "ClarabelSolver":
        """Clarabel at tighter tolerances: Algorithm 2 asks it when a result fails its certificate."""
        if self._exact is None:
            self._exact = ClarabelSolver(self.settings, tol=min(self.settings.tol, 1e-10),
                                         max_iter=max(self.settings.max_iter, 400))
        return self._exact

    def assemble(self, problem: StepProblem, x_ref: np.ndarray | None = None, scale: bool = True):
        """(P_upper, q, A, b, cone list) in Clarabel's form, in the shifted unknown d = x − x_ref."""
        import clarabel

        A_blocks, b_blocks, cones = [], [], []
        if problem.Aeq is not None and problem.Aeq.shape[0]:
            A_blocks.append(problem.Aeq)
            b_blocks.append(problem.beq)
            cones.append(clarabel.ZeroConeT(problem.Aeq.shape[0]))
        if problem.Ain is not None and problem.Ain.shape[0]:
            A_blocks.append(problem.Ain)
            b_blocks.append(problem.bin)
            cones.append(clarabel.NonnegativeConeT(problem.Ain.shape[0]))
        la, lb, lc = lmi_rows(problem)
        A_blocks += la
        b_blocks += lb
        for size, count in lc:
            cones += [clarabel.PSDTriangleConeT(size)] * count
        A = sp.vstack(A_blocks).tocsc() if A_blocks else sp.csc_matrix((0, problem.N))
        b = np.concatenate(b_blocks) if b_blocks else np.zeros(0)
        # Clarabel's gap tolerances are partly absolute: scale the objective to order one so
        # that a tiny objective (a normalized fitting energy of 1e-6, say) is still solved to
        # full relative accuracy. The minimizer does not change; objectives are recomputed.
        P = sp.triu(problem.P).tocsc()
        q = np.asarray(problem.q, dtype=float)
        if x_ref is not None:
            # the objective ½xᵀPx + qᵀx + c is often a small difference of large terms (a fit
            # near its minimum); relative to a point near the solution it is not
            q = q + problem.P @ x_ref
            b = b - A @ x_ref
        mag = max(np.abs(P.data).max() if P.nnz else 0.0, np.abs(q).max() if len(q) else 0.0)
        if scale and mag > 0:
            P, q = P / mag, q / mag
        return P, q, A, b, cones

    def _attempt(self, problem: StepProblem, x_ref: np.ndarray | None, scale: bool):
        import clarabel

        P, q, A, b, cones = self.assemble(problem, x_ref, scale=scale)
        st = clarabel.DefaultSettings()
        cfg = self.settings
        st.verbose = cfg.verbose
        st.max_iter = cfg.max_iter
        st.tol_gap_abs = st.tol_gap_rel = st.tol_feas = cfg.tol
        if cfg.almost_tol > 0:
            st.reduced_tol_gap_abs = st.reduced_tol_gap_rel = st.reduced_tol_feas = cfg.almost_tol
        for key, val in cfg.options:
            setattr(st, key, val)
        sol = clarabel.DefaultSolver(P, q, A, b, cones, st).solve()
        x = np.asarray(sol.x) + (x_ref if x_ref is not None else 0.0)
        return sol, x, str(sol.status)

    def _acceptable(self, problem, sol, x, status):
        gap = abs(sol.obj_val - sol.obj_val_dual) / max(1.0, abs(sol.obj_val))
        worst = problem.worst_violation(x) if status in ("Solved", "AlmostSolved") else np.inf
        if status == "Solved":
            return "solved", gap, worst
        tol = self.settings.almost_tol
        if status == "AlmostSolved" and tol > 0 and gap <= tol and worst <= tol:
            return "almost_solved", gap, worst
        return None, gap, worst

    def solve(self, problem: StepProblem, warm: WarmStart | None = None) -> StepResult:
        t0 = time.perf_counter()
        warm = as_warm(warm)
        # First relative to the warm iterate with the objective scaled to order one (accurate
        # on small objectives); if clarabel stalls on that form, the plain form as given.
        attempts = []
        x_ref = reference_point(problem, warm)
        if x_ref is not None:
            attempts.append((x_ref, True))
        attempts.append((None, False))
        t1 = time.perf_counter()
        for i, (ref, scale) in enumerate(attempts):
            sol, x, status = self._attempt(problem, ref, scale)
            out_status, gap, worst = self._acceptable(problem, sol, x, status)
            if out_status is not None:
                break
            if i + 1 == len(attempts):
                if "PrimalInfeasible" in status:  # DualInfeasible means unbounded: SolverError
                    raise InfeasibleError(f"clarabel: the step problem is infeasible (status {status})")
                raise SolverError(f"clarabel did not solve the step problem: status {status} after "
                                  f"{sol.iterations} iterations (relative gap {gap:.1e}, {problem.m} blocks, "
                                  f"{problem.N} unknowns); try ClarabelSolver(tol=1e-7) or another backend")
        if out_status == "almost_solved":
            warnings.warn(f"clarabel: AlmostSolved accepted (relative gap {gap:.1e}, measured "
                          f"violation {worst:.1e}, both ≤ {self.settings.almost_tol:g})", stacklevel=2)
        t2 = time.perf_counter()
        return StepResult(x=x, objective=problem.objective(x), status=out_status, backend=self.name,
                          certificate=certify(problem, x, self.settings.cert_tol),
                          build_s=t1 - t0, solve_s=t2 - t1, iterations=int(sol.iterations),
                          warm=WarmStart(x=x.copy()), info=ClarabelInfo(gap=gap, clarabel_status=status))
