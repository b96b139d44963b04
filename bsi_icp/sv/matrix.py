"""Algorithm 1 (paper §5): the meta-problem for one n×n matrix, any n, any convex cvxpy f.

    minimize    f(A, γ, Γ)
    subject to  g_i(A, γ, Γ) ≤ 0,   σmin(A) ≥ γ,   σmax(A) ≤ Γ,   det A ≥ 0          (10)

with f, g_i convex, decreasing in γ and increasing in Γ (Definition 1). Each iteration solves
the SDP (11) for the rotation R⁽ⁿ⁾ of the polar decomposition A⁽ⁿ⁾ = R⁽ⁿ⁾S⁽ⁿ⁾:

    minimize f(A, γ, Γ)  s.t.  g_i ≤ 0,  [[Γ I, A], [Aᵀ, Γ I]] ⪰ 0 (A ∈ C^Γ),
                               sym(R⁽ⁿ⁾ᵀ A) ⪰ γ I (A ∈ R⁽ⁿ⁾ C_γ),  γ ≥ 0,

and stops when ‖A⁽ⁿ⁺¹⁾ − A⁽ⁿ⁾‖_F ≤ ε. γ ≥ 0 is what makes R C_γ ⊂ I_γ (Theorem 1), so the
returned A satisfies σmin ≥ γ, σmax ≤ Γ and det ≥ 0 exactly as the SDP does. A⁽ⁿ⁾ lies in
R⁽ⁿ⁾C_γ, so the functional never increases; that is checked (``on_increase``).

Phase I: when (11) is infeasible for the rotation of A⁽⁰⁾, the LMIs are relaxed by a scalar t
(Γ + t, γ − t) and Algorithm 1 minimizes t (t ≥ ``t_floor``) until t < 0; the A found is then
strictly inside I_γ ∩ C^Γ with the g_i satisfied, so its own rotation makes (11) feasible.

f and g_i are Python callables ``(A, gamma, Gamma) -> cvxpy expression`` on cvxpy expressions
``A (n, n)`` and scalars; the rotation is a cvxpy Parameter, so the problem is compiled once.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable, Sequence

import numpy as np

from ..errors import ConfigError, InfeasibleError, SolverError
from .polar import closest_rotation


@dataclass
class Alg1Result:
    """Output of :func:`algorithm1`: the minimizer, its bounds and the per-iteration history.

    ``history`` has one dict per iteration: ``iteration``, ``objective`` (f at the SDP
    minimizer), ``change`` (‖A⁽ⁿ⁺¹⁾ − A⁽ⁿ⁾‖_F), ``sigma_min``, ``sigma_max``, ``det``, ``status``.
    ``monotone`` is False when the functional increased beyond solver tolerance somewhere
    (only possible with ``on_increase='record'``).
    """

    A: np.ndarray
    gamma: float
    Gamma: float
    history: list = field(default_factory=list)
    converged: bool = False
    phase1_iterations: int = 0
    monotone: bool = True

    @property
    def objective(self) -> float:
        return self.history[-1]["objective"] if self.history else float("nan")


Func = Callable[..., object]


class _Model:
    """The SDP (11), optionally relaxed by t for phase I, compiled once with R a Parameter."""

    def __init__(self, f: Func | None, constraints: Sequence[Func], n: int, phase1: bool,
                 t_floor: float):
        import cvxpy as cp

        self.A = cp.Variable((n, n), name="A")
        self.gamma = cp.Variable(name="gamma")
        self.Gamma = cp.Variable(name="Gamma")
        self.R = cp.Parameter((n, n), name="R")
        self.t = cp.Variable(name="t") if phase1 else None
        relax = self.t if phase1 else 0.0
        eye = np.eye(n)
        upper = cp.bmat([[(self.Gamma + relax) * eye, self.A], [self.A.T, (self.Gamma + relax) * eye]])
        RA = self.R.T @ self.A
        lower = 0.5 * (RA + RA.T) - (self.gamma - relax) * eye
        cons = [0.5 * (upper + upper.T) >> 0, 0.5 * (lower + lower.T) >> 0, self.gamma >= 0]
        for i, g in enumerate(constraints):
            expr = g(self.A, self.gamma, self.Gamma)
            cons.append(_as_expression(expr, f"constraint {i}") <= 0)
        if phase1:
            cons.append(self.t >= t_floor)
            objective = self.t
        else:
            objective = _as_expression(f(self.A, self.gamma, self.Gamma), "f")
        self.objective = objective
        self.problem = cp.Problem(cp.Minimize(objective), cons)
        if not self.problem.is_dcp(dpp=True):
            raise ConfigError("algorithm1: f and the constraints must be convex (DCP) cvxpy "
                              "expressions in (A, gamma, Gamma); g_i(...) <= 0 needs g_i convex")

    def solve(self, R: np.ndarray, solver: str, opts: dict) -> str:
        import cvxpy as cp

        self.R.value = R
        try:
            self.problem.solve(solver=solver, **opts)
        except cp.error.SolverError as exc:
            raise SolverError(f"algorithm1: solver {solver} failed ({exc})") from exc
        return self.problem.status


def _as_expression(expr, what: str):
    import cvxpy as cp

    if not isinstance(expr, cp.Expression):
        raise ConfigError(f"algorithm1: {what} must return a cvxpy expression, got {type(expr).__name__}")
    if expr.size != 1:
        raise ConfigError(f"algorithm1: {what} must be scalar, got shape {expr.shape}")
    return expr


def algorithm1(f: Func, constraints: Sequence[Func] = (), n: int = 3, A0: np.ndarray | None = None, *,
               eps: float = 1e-6, max_iter: int = 50, solver: str = "CLARABEL",
               on_increase: str = "raise", increase_tol: float = 1e-7, phase1: bool = True,
               phase1_max_iter: int = 30, t_floor: float = -1.0, solver_opts: dict | None = None,
               callback: Callable[[dict], None] | None = None) -> Alg1Result:
    """Run Algorithm 1 from ``A0 (n, n)`` (identity when None).

    ``f(A, gamma, Gamma)`` and each ``g(A, gamma, Gamma)`` in ``constraints`` return scalar
    cvxpy expressions (g ≤ 0 is imposed). Stops when ‖A⁽ⁿ⁺¹⁾ − A⁽ⁿ⁾‖_F ≤ ``eps`` or after
    ``max_iter`` iterations (then ``converged`` is False). An increase of f by more than
    ``increase_tol`` (relative to max(1, |f|)) raises SolverError (``on_increase='raise'``) or
    is recorded (``'record'``: ``result.monotone = False`` and ``history[i]['increase']``).
    Raises InfeasibleError when phase I cannot reach t < 0.
    """
    import cvxpy as cp

    if on_increase not in ("raise", "record"):
        raise ConfigError(f"algorithm1: on_increase must be 'raise' or 'record', got {on_increase!r}")
    A = np.eye(n) if A0 is None else np.asarray(A0, dtype=float)
    if A.shape != (n, n):
        raise ConfigError(f"algorithm1: A0 must have shape ({n}, {n}), got {A.shape}")
    opts = dict(solver_opts or {})
    model = _Model(f, constraints, n, phase1=False, t_floor=t_floor)

    n_phase1 = 0
    status = model.solve(closest_rotation(A), solver, opts)
    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        if not phase1:
            raise InfeasibleError("algorithm1: the SDP is infeasible for the rotation of A0; "
                                  "enable phase1 or give a feasible A0")
        A, n_phase1 = _phase_one(f, constraints, n, A, solver, opts, phase1_max_iter, t_floor)
        status = model.solve(closest_rotation(A), solver, opts)

    history, prev, monotone, converged = [], None, True, False
    for it in range(max_iter):
        if it > 0:
            status = model.solve(closest_rotation(A), solver, opts)
        _check_status(status, it)
        A_new = np.asarray(model.A.value, dtype=float)
        obj = float(model.objective.value)
        change = float(np.linalg.norm(A_new - A))
        sig = np.linalg.svd(A_new, compute_uv=False)
        entry = {"iteration": it, "objective": obj, "change": change, "sigma_min": float(sig[-1]),
                 "sigma_max": float(sig[0]), "det": float(np.linalg.det(A_new)), "status": status,
                 "gamma": float(model.gamma.value), "Gamma": float(model.Gamma.value)}
        if prev is not None and obj > prev + increase_tol * max(1.0, abs(prev)):
            if on_increase == "raise":
                raise SolverError(f"algorithm1: the functional increased from {prev:.10g} to {obj:.10g} "
                                  f"at iteration {it}; the solver tolerance is too loose")
            entry["increase"] = obj - prev
            monotone = False
        history.append(entry)
        if callback is not None:
            callback(entry)
        A, prev = A_new, obj
        if change <= eps:
            converged = True
            break
    return Alg1Result(A, float(model.gamma.value), float(model.Gamma.value), history, converged,
                      n_phase1, monotone)


def _check_status(status: str, it: int) -> None:
    import cvxpy as cp

    if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
        # cannot happen after a feasible iterate (A⁽ⁿ⁾ ∈ R⁽ⁿ⁾C_γ); a solver failure if it does
        raise InfeasibleError(f"algorithm1: the SDP became infeasible at iteration {it} (status {status})")
    if status != cp.OPTIMAL:
        raise SolverError(f"algorithm1: the SDP was not solved at iteration {it} (status {status})")


def _phase_one(f, constraints, n, A, solver, opts, max_iter, t_floor, margin=1e-7):
    """Minimize the LMI relaxation t by Algorithm 1 until t < −margin; returns (A, iterations)."""
    import cvxpy as cp

    model = _Model(None, constraints, n, phase1=True, t_floor=t_floor)
    best = np.inf
    for it in range(max_iter):
        status = model.solve(closest_rotation(A), solver, opts)
        if status in (cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE):
            raise InfeasibleError("algorithm1: the constraints g_i ≤ 0 with γ ≥ 0 are infeasible "
                                  "for every A (phase I has no solution)")
        _check_status(status, it)
        A = np.asarray(model.A.value, dtype=float)
        t = float(model.t.value)
        if t < -margin:
            return A, it + 1
        if t >= best - 1e-9 * max(1.0, abs(best)):
            break
        best = t
    raise InfeasibleError(f"algorithm1: phase I stopped at t = {t:.3g} ≥ 0: no feasible rotation was "
                          "found from A0; relax the constraints or give another A0")


def toy_problem(B: np.ndarray, Gamma: float, **kwargs) -> Alg1Result:
    """The paper's problem (1) with f(A) = ‖A − B‖²_F: 1/Γ ≤ σmin(A), σmax(A) ≤ Γ, det A ≥ 0."""
    import cvxpy as cp

    B = np.asarray(B, dtype=float)
    return algorithm1(lambda A, g, G: cp.sum_squares(A - B),
                      [lambda A, g, G: 1.0 / Gamma - g, lambda A, g, G: G - Gamma],
                      n=B.shape[0], **kwargs)


def toy_solution(B: np.ndarray, Gamma: float) -> np.ndarray:
    """The global minimizer of :func:`toy_problem` in closed form, ``(n, n)``.

    With the signed SVD B = U diag(σ̃) Vᵀ (U, V ∈ SO(n), σ̃_n < 0 iff det B < 0), the
    set {1/Γ ≤ σ ≤ Γ, det ≥ 0} is invariant under SO(n) × SO(n), so the nearest point keeps
    U, V and clamps σ̃ to [1/Γ, Γ] (a negative σ̃_n becomes 1/Γ).
    """
    U, s, Vt = np.linalg.svd(np.asarray(B, dtype=float))
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    U[:, -1] *= sign
    s[-1] *= sign
    return (U * np.clip(s, 1.0 / Gamma, Gamma)) @ Vt
