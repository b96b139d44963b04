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
    """A backend by name.

    Parameters
    ----------
    name : str
        One of ``BACKENDS``; ``cvxpy:SOLVER`` picks cvxpy's conic solver (``cvxpy:SCS``) and
        ``active:INNER`` the active set's inner backend (``active:clarabel``).
    **options
        Fields of the backend's settings dataclass by name (``IPMSettings``, …); for
        ``active``, fields it does not have go to its inner backend.

    Returns
    -------
    StepSolver
        The backend, with ``solve(problem, warm=None) -> StepResult``: the minimizer ``x (N,)``
        of ½xᵀPx + qᵀx over the problem's constraints and block bounds, its objective, status
        and typed ``info`` (iterations, certificate).

    Raises
    ------
    ConfigError
        An unknown name.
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

        return AdmmSolver(**options)
    if base == "active":
        from .active import ActiveSetSolver

        return ActiveSetSolver(inner=sub or "ipm", **options)
    if base == "ipm":
        from .ipm import IPMSolver

        return IPMSolver(**options)
    if base == "direct":
        from .direct import DirectSolver

        return DirectSolver(**options)
    raise ConfigError(f"unknown solver {name!r}; choose one of {', '.join(BACKENDS)} "
                      "(cvxpy:SOLVER for a specific cvxpy solver)")
