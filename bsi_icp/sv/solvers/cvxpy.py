"""Exact backend through cvxpy: a StepProblem as one cvxpy model, handed to any conic solver.

The model has a single vector variable x (N,):

    minimize    ½ quad_form(x, P) + qᵀx + c
    subject to  Aeq x = beq,  Ain x ≤ bin,
                reshape(K_up x + k_up, (k, 2d, 2d)) ⪰ 0     one batched PSD constraint (eq. 5)
                reshape(K_lo x + k_lo, (k, d, d))  ⪰ 0      one batched PSD constraint (eq. 7)

where vec(M_j) = C_j [vec A_j; bound_j] with the LMI coefficient tensors of
:mod:`bsi_icp.sv.sets`, so K = blockdiag(C_j) Z is one sparse product (Z stacks the rows of J and
of the bound's G per block, as in the clarabel backend). cvxpy ≥ 1.6 accepts an N-d expression
in a PSD constraint as a batch of cones, so there is no Python loop over blocks.

Status: ``optimal`` is accepted; ``infeasible``/``infeasible_inaccurate`` raise
InfeasibleError; anything else raises SolverError naming the status. The one exception is the
policy of the clarabel backend for degenerate problems: with CLARABEL, its reduced tolerances
are tightened to ``almost_tol`` (so ``optimal_inaccurate`` means a gap ≤ ``almost_tol``), and
``optimal_inaccurate`` is accepted, with status ``almost_solved`` and a warning, only when
the violation measured from x is ≤ ``almost_tol`` too. ``almost_tol=0`` rejects it.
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
from .clarabel import _block_diag, _stacked, reference_point


def lmi_affine(problem: StepProblem, bound: Bound, which: str) -> tuple[sp.csr_matrix, np.ndarray, int]:
    """Sparse ``K (k s², N)`` and ``k0 (k s²,)`` with vec(M_j) = (K x + k0) rows for block j.

    ``which`` is ``"upper"`` (M_j = [[Γ_j I, A_j], [A_jᵀ, Γ_j I]], s = 2d) or ``"lower"``
    (M_j = sym(R_jᵀ A_j) − γ_j I, s = d). Row-major vec of each s×s matrix.
    """
    d = problem.d
    k = len(bound.idx)
    Z, z0 = _stacked(problem, bound)
    if which == "upper":
        s = 2 * d
        C = sets.upper_lmi_coefficients(d).reshape(s * s, d * d + 1)
        Bd = _block_diag(np.broadcast_to(C, (k,) + C.shape))
    else:
        s = d
        R = problem.rotations()[bound.idx]
        Bd = _block_diag(sets.lower_lmi_coefficients(R).reshape(k, s * s, d * d + 1))
    return sp.csr_matrix(Bd @ Z), Bd @ z0, s


@dataclass(frozen=True)
class CvxpySettings:
    """Settings of :class:`CvxpySolver`: ``solver`` the conic solver cvxpy calls (any of
    ``cvxpy.installed_solvers()``); ``almost_tol`` as in the clarabel backend (CLARABEL only);
    ``cert_tol`` the relative residual the certificate allows; ``options`` further keyword
    arguments of ``cvxpy.Problem.solve`` by name."""

    solver: str = "CLARABEL"
    verbose: bool = False
    almost_tol: float = 1e-6
    cert_tol: float = 1e-7
    options: tuple = ()


@dataclass
class CvxpyInfo(SolveInfo):
    """``solver_status``: cvxpy's status; ``shifted_objective``: its objective value in the
    shifted unknown d = x − x_ref."""

    solver_status: str = ""
    shifted_objective: float = float("nan")


class CvxpySolver:
    """``solve(problem, warm=None) -> StepResult`` through cvxpy with a conic solver."""

    def __init__(self, settings: CvxpySettings | None = None, **overrides):
        import cvxpy as cp

        known = set(CvxpySettings.__dataclass_fields__)
        named = {k: v for k, v in overrides.items() if k in known}
        extra = {k: v for k, v in overrides.items() if k not in known}
        cfg = settings_of(CvxpySettings, settings, named)
        solver = cfg.solver.upper()
        if solver not in cp.installed_solvers():
            from ...errors import ConfigError

            raise ConfigError(f"cvxpy solver {solver!r} is not installed; installed: "
                              f"{', '.join(cp.installed_solvers())}")
        opts = dict(cfg.options, **extra)
        # the batched (3-d) LMI expressions need the SciPy canonicalization backend; naming it
        # avoids cvxpy's fallback warning
        opts.setdefault("canon_backend", cp.SCIPY_CANON_BACKEND)
        almost = cfg.almost_tol if solver == "CLARABEL" else 0.0
        if almost > 0:
            for key in ("reduced_tol_gap_abs", "reduced_tol_gap_rel", "reduced_tol_feas"):
                opts.setdefault(key, almost)
        self.settings = settings_of(CvxpySettings, cfg, {"solver": solver, "almost_tol": almost,
                                                         "options": tuple(sorted(opts.items()))})
        self.name = "cvxpy" if solver == "CLARABEL" else f"cvxpy:{solver}"

    @property
    def exact(self):
        """The clarabel backend: Algorithm 2 asks it when a result fails its certificate."""
        from .clarabel import ClarabelSolver

        return ClarabelSolver()

    def model(self, problem: StepProblem, x_ref: np.ndarray | None = None):
        """(cvxpy.Problem, d variable) for ``problem`` in d = x − x_ref (as the clarabel
        backend: the objective relative to a point near the solution is well scaled)."""
        import cvxpy as cp

        x_ref = np.zeros(problem.N) if x_ref is None else x_ref
        d = cp.Variable(problem.N, name="d")
        x = d + x_ref
        P = sp.csc_matrix(problem.P)
        obj = (problem.q + P @ x_ref) @ d
        if P.nnz:
            obj = obj + 0.5 * cp.quad_form(d, P, assume_PSD=True)
        cons = []
        if problem.Aeq is not None and problem.Aeq.shape[0]:
            cons.append(sp.csr_matrix(problem.Aeq) @ x == problem.beq)
        if problem.Ain is not None and problem.Ain.shape[0]:
            cons.append(sp.csr_matrix(problem.Ain) @ x <= problem.bin)
        for which in ("upper", "lower"):
            bound = getattr(problem, which)
            if bound is None or not len(bound.idx):
                continue
            K, k0, s = lmi_affine(problem, bound, which)
            M = cp.reshape(K @ x + k0, (len(bound.idx), s, s), order="C")
            cons.append(M >> 0)
        return cp.Problem(cp.Minimize(obj), cons), d

    def solve(self, problem: StepProblem, warm: WarmStart | None = None) -> StepResult:
        import cvxpy as cp

        t0 = time.perf_counter()
        cfg = self.settings
        opts = dict(cfg.options)
        x_ref = reference_point(problem, as_warm(warm))
        x_ref = np.zeros(problem.N) if x_ref is None else x_ref
        prob, x = self.model(problem, x_ref)
        t1 = time.perf_counter()
        try:
            prob.solve(solver=cfg.solver, verbose=cfg.verbose, **opts)
        except cp.error.SolverError:
            # the shifted model can stall where the plain one does not (degenerate optima)
            x_ref = np.zeros(problem.N)
            prob, x = self.model(problem, x_ref)
            try:
                prob.solve(solver=cfg.solver, verbose=cfg.verbose, **opts)
            except cp.error.SolverError as exc:
                raise SolverError(f"{self.name}: the conic solver failed on the step problem ({exc}); "
                                  "try another backend") from exc
        t2 = time.perf_counter()
        status = prob.status
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise InfeasibleError(f"{self.name}: the step problem is infeasible (status {status})")
        xv = None if x.value is None else np.asarray(x.value, dtype=float) + x_ref
        out_status = "solved"
        if status == cp.OPTIMAL_INACCURATE and cfg.almost_tol > 0 and xv is not None \
                and problem.worst_violation(xv) <= cfg.almost_tol:
            out_status = "almost_solved"
            warnings.warn(f"{self.name}: optimal_inaccurate accepted (gap ≤ {cfg.almost_tol:g} by the "
                          f"solver, measured violation {problem.worst_violation(xv):.1e})", stacklevel=2)
        elif status != cp.OPTIMAL or xv is None:
            raise SolverError(f"{self.name} did not solve the step problem: status {status} "
                              f"({problem.m} blocks, {problem.N} unknowns)")
        compile_s = float(getattr(prob, "compilation_time", None) or 0.0)
        stats = prob.solver_stats
        return StepResult(x=xv, objective=problem.objective(xv), status=out_status, backend=self.name,
                          build_s=(t1 - t0) + compile_s, solve_s=(t2 - t1) - compile_s,
                          iterations=int(stats.num_iters or 0) if stats is not None else 0,
                          certificate=certify(problem, xv, cfg.cert_tol), warm=WarmStart(x=xv.copy()),
                          info=CvxpyInfo(solver_status=status, shifted_objective=float(prob.value)))
