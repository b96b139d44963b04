"""Direct sparse solver for StepProblems without singular-value bounds or inequalities.

Such a round is an equality-constrained QP, solved exactly from its KKT system

    [P  Aeqᵀ] [x]   [−q ]
    [Aeq  0 ] [λ] = [beq]

with one sparse LU factorization (SuperLU), cached across rounds that share the structure
(the ARAP local/global iteration changes only q). This is the "global step" of local/global
ARAP used by the baseline ICP.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from ...errors import SolverError
from ..step import StepProblem, StepResult, certify
from .base import WarmStart, settings_of


@dataclass(frozen=True)
class DirectSettings:
    """``regularization``: relative ridge on the KKT matrix; ``cert_tol``: the absolute
    equality residual |Aeq x − beq| the certificate allows (the ridge leaves about
    regularization · |λ|)."""

    regularization: float = 1e-12
    cert_tol: float = 1e-7


class DirectSolver:
    """``solve(problem, warm=None) -> StepResult`` for rounds with no bounds and no inequalities."""

    name = "direct"

    def __init__(self, settings: DirectSettings | None = None, **overrides):
        self.settings = settings_of(DirectSettings, settings, overrides)
        self.reg = self.settings.regularization
        self.exact = None  # the KKT solve is exact: nothing to solve again
        self._key = None
        self._lu = None

    def _factor(self, problem: StepProblem):
        key = (problem.structure_id, problem.N)
        if self._key == key:
            return self._lu
        P = sp.csc_matrix(problem.P)
        N = problem.N
        reg = self.reg * max(1.0, abs(P.diagonal()).max())
        if problem.Aeq is not None and problem.Aeq.shape[0]:
            E = sp.csc_matrix(problem.Aeq)
            K = sp.bmat([[P + reg * sp.eye(N), E.T], [E, -reg * sp.eye(E.shape[0])]], format="csc")
        else:
            K = sp.csc_matrix(P + reg * sp.eye(N))
        try:
            self._lu = spla.splu(K)
        except RuntimeError as exc:
            raise SolverError(f"direct solver: the KKT matrix is singular ({exc}); the energy does not "
                              "determine the map (add handles or a fitting term)") from None
        self._key = key
        return self._lu

    def solve(self, problem: StepProblem, warm: WarmStart | None = None) -> StepResult:
        if problem.upper is not None or problem.lower is not None or (problem.Ain is not None and problem.Ain.shape[0]):
            raise SolverError("direct solver handles only problems without singular-value bounds and inequalities")
        t0 = time.perf_counter()
        lu = self._factor(problem)
        t1 = time.perf_counter()
        rhs = -np.asarray(problem.q, dtype=float)
        if problem.Aeq is not None and problem.Aeq.shape[0]:
            rhs = np.r_[rhs, problem.beq]
        sol = lu.solve(rhs)
        x = sol[: problem.N]
        if not np.all(np.isfinite(x)):
            raise SolverError("direct solver: the solution is not finite (singular energy)")
        return StepResult(x=x, objective=problem.objective(x), status="solved", backend=self.name,
                          certificate=certify(problem, x, self.settings.cert_tol),
                          build_s=t1 - t0, solve_s=time.perf_counter() - t1, iterations=1,
                          warm=WarmStart(x=x.copy()))


def qp_minimizer(problem: StepProblem, reg: float = 1e-13) -> np.ndarray:
    """argmin ½xᵀPx + qᵀx subject to Aeq x = beq only (bounds and inequalities dropped).

    A ridge of ``reg`` (relative) keeps the KKT matrix regular; unknowns the objective ignores
    entirely (the bsi scale s) get a unit ridge, which puts them at 0 without moving the rest.
    """
    P = sp.csc_matrix(problem.P)
    N = problem.N
    d = np.abs(P.diagonal())
    scale = max(1.0, d.max() if len(d) else 1.0)
    ridge = reg * scale
    K = P + sp.diags(np.where(d == 0, scale, ridge))
    rhs = -np.asarray(problem.q, dtype=float)
    if problem.Aeq is None or not problem.Aeq.shape[0]:
        from .spd import NotPositiveDefinite, SPDFactor

        try:  # P ⪰ 0 plus the ridge: Cholesky (CHOLMOD where installed)
            x = SPDFactor(K).solve(rhs)
            if np.all(np.isfinite(x)):
                return x
        except NotPositiveDefinite:
            pass
    else:
        E = sp.csc_matrix(problem.Aeq)
        K = sp.bmat([[K, E.T], [E, -ridge * sp.eye(E.shape[0])]], format="csc")
        rhs = np.r_[rhs, problem.beq]
    try:
        x = spla.splu(sp.csc_matrix(K)).solve(rhs)[:N]
    except RuntimeError:
        return np.zeros(N)
    return x if np.all(np.isfinite(x)) else np.zeros(N)
