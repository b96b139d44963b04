"""Backends for :class:`~bsi_icp.sv.step.StepProblem`: each is a :class:`.base.StepSolver`,
``solve(problem, warm=None) -> StepResult`` with a certificate measured from x.

``active``    exact: the structured interior point (``ipm``) on a working set of blocks, grown
              until every block holds (``active:clarabel`` for clarabel inside)
``ipm``       exact structured primal-dual interior point (reduced N×N Newton system)
``clarabel``  exact interior point, assembled directly (default exact backend)
``cvxpy``     exact, through cvxpy with any installed conic solver (``cvxpy:SCS``, ``cvxpy:MOSEK``)
``admm``      structured first-order solver with certified output (fast default)
``direct``    sparse KKT solve for rounds with no bounds (local/global ARAP)
"""

from __future__ import annotations

from ...errors import ConfigError
from .base import SolveInfo, StepSolver, WarmStart, WorkingSet  # noqa: F401

BACKENDS = ("active", "admm", "clarabel", "cvxpy", "direct", "ipm")


def get_solver(name: str = "clarabel", **options) -> StepSolver:
    """A backend for :class:`~bsi_icp.sv.step.StepProblem`, by name (docs/solver.md).

    Parameters
    ----------
    name : str
        One of ``BACKENDS``; ``cvxpy:SOLVER`` picks cvxpy's conic solver (``cvxpy:SCS``) and
        ``active:INNER`` the backend inside the working set (``active:clarabel``).
    **options
        Fields of the backend's settings dataclass by name (``IPMSettings``, …); for
        ``active``, fields it does not have go to its inner backend.

    Returns
    -------
    StepSolver
        ``solve(problem, warm=None) -> StepResult``: the minimizer ``x (N,)`` of
        ½xᵀPx + qᵀx + c over the problem's constraints and block bounds, its objective, its
        certificate measured from x (``status`` "solved" only when it holds), the warm start
        of the next round and the backend's diagnostics (``info``).

    Raises
    ------
    ConfigError
        An unknown name, or a settings field the backend does not have.
    """
    base, _, sub = name.partition(":")
    if base == "clarabel":
        from .clarabel import ClarabelSolver

        return ClarabelSolver(**options)
    if base == "cvxpy":
        from .cvxpy import CvxpySolver

        return CvxpySolver(solver=sub or "CLARABEL", **options)
    if base == "admm":
        from .admm import AdmmSolver

        fallback = options.get("fallback", "clarabel")
        if fallback not in (None, "clarabel"):
            return AdmmSolver(fallback_solver=get_solver(fallback), **options)
        return AdmmSolver(**options)
    if base == "active":
        from .active import ActiveSetSolver, ActiveSettings

        own = {k: v for k, v in options.items() if k in ActiveSettings.__dataclass_fields__}
        inner_name = own.pop("inner", None) or sub or "ipm"
        inner = get_solver(inner_name, **{k: v for k, v in options.items() if k not in ActiveSettings.__dataclass_fields__})
        return ActiveSetSolver(inner_solver=inner, inner=inner_name, **own)
    if base == "ipm":
        from .ipm import IPMSolver

        return IPMSolver(**options)
    if base == "direct":
        from .direct import DirectSolver

        return DirectSolver(**options)
    raise ConfigError(f"unknown solver {name!r}; choose one of {', '.join(BACKENDS)} "
                      "(cvxpy:SOLVER for a specific cvxpy solver)")
