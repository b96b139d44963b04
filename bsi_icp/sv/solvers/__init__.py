"""Backends for :class:`~bsi_icp.sv.step.StepProblem`: each has ``solve(problem, warm=None)``.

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

BACKENDS = ("active", "admm", "clarabel", "cvxpy", "direct", "ipm")


def get_solver(name: str = "clarabel", **options):
    """A backend for :class:`~bsi_icp.sv.step.StepProblem`, by name (docs/solver.md).

    Parameters
    ----------
    name : str
        ``active``, ``ipm``, ``clarabel``, ``admm``, ``direct``, ``cvxpy``; ``cvxpy:SOLVER`` picks
        cvxpy's conic solver (``cvxpy:SCS``), ``active:NAME`` the backend inside the working set
        (``active:clarabel``).
    **options
        Keyword arguments of the backend's constructor.

    Returns
    -------
    object
        A solver with ``solve(problem, warm=None) -> StepResult``: the minimizer ``x (N,)`` of
        ½xᵀPx + qᵀx over the problem's constraints and block bounds, its objective, status and
        ``info`` (iterations, certificate).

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
