"""The interface every step-problem backend implements, and the types they exchange.

A backend is a :class:`StepSolver`: ``solve(problem, warm=None) -> StepResult``. It returns x
(N,) with its :class:`~bsi_icp.sv.step.Certificate` measured from x, the :class:`WarmStart`
that the next round's solve may start from, and its diagnostics as a :class:`SolveInfo`
(a backend's own subclass). Settings are one frozen dataclass per backend
(``IPMSettings``, ``ActiveSettings``, …), passed whole or overridden by name:
``IPMSolver(opt_tol=1e-3)`` is ``IPMSolver(IPMSettings(opt_tol=1e-3))``.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Protocol, runtime_checkable

import numpy as np

from ...errors import ConfigError
from ..step import StepProblem, StepResult


@dataclass
class WorkingSet:
    """Which block bounds an active-set solve kept, for the next round's seed.

    ``m``: the number of blocks of the problem they belong to; ``active``, ``tight`` and
    ``band``: ``(2, m)`` bool (row 0 upper, row 1 lower bounds): the final working set, the
    bounds within ``seed_slack`` of their limit and those within ``seed_band``.
    """

    m: int
    tight: np.ndarray
    band: np.ndarray
    active: np.ndarray | None = None


@dataclass
class WarmStart:
    """What a solve starts from; every field may be None (a cold start).

    ``x (N,)``        a point near the solution: the previous round's minimizer (the exact
                      backends solve relative to it; the active set measures its bounds there)
    ``R (k, 3, 3)``   the rotations of x's round's lower blocks (how far the cones turned)
    ``start_shift``   least eigenvalue the interior point's starting slacks are raised to
    ``keep_state``    ask the interior point to return an interior iterate (``state``)
    ``state``         an interior iterate of the same problem on fewer blocks
                      (:class:`bsi_icp.sv.solvers.ipm.start.InteriorState`)
    ``working``       the active set's seeds (:class:`WorkingSet`)
    ``admm``          ADMM's copies, duals and penalty (:class:`bsi_icp.sv.solvers.admm.AdmmState`)
    """

    x: np.ndarray | None = None
    R: np.ndarray | None = None
    start_shift: float | None = None
    keep_state: bool = False
    state: object = None
    working: WorkingSet | None = None
    admm: object = None

    def x_for(self, problem: StepProblem) -> np.ndarray | None:
        """x as floats when it has the problem's N unknowns, else None."""
        if self.x is None or len(self.x) != problem.N:
            return None
        return np.asarray(self.x, dtype=float)

    def replace(self, **changes) -> "WarmStart":
        return dataclasses.replace(self, **changes)


@dataclass
class SolveInfo:
    """Diagnostics of one solve; backends extend it with their own fields."""


@runtime_checkable
class StepSolver(Protocol):
    """A backend for :class:`~bsi_icp.sv.step.StepProblem`.

    ``solve`` returns the minimizer with its certificate measured from x; ``status`` is
    "solved" only for a certified x. It raises :class:`~bsi_icp.errors.InfeasibleError` when
    the problem has no feasible point and :class:`~bsi_icp.errors.SolverError` when it failed.
    """

    name: str

    def solve(self, problem: StepProblem, warm: WarmStart | None = None) -> StepResult: ...


def settings_of(cls, settings, overrides: dict):
    """``settings`` (an instance of the dataclass ``cls``, or None for its defaults) with the
    fields named in ``overrides`` replaced; an unknown name is a ConfigError naming the fields."""
    base = settings if settings is not None else cls()
    if not isinstance(base, cls):
        raise ConfigError(f"{cls.__name__} expected, got {type(base).__name__}")
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(overrides) - names)
    if unknown:
        raise ConfigError(f"unknown {cls.__name__} field(s) {', '.join(unknown)}; "
                          f"known: {', '.join(sorted(names))}")
    return dataclasses.replace(base, **overrides) if overrides else base


def as_warm(warm) -> WarmStart:
    """``warm`` as a WarmStart (None: a cold start)."""
    if warm is None:
        return WarmStart()
    if not isinstance(warm, WarmStart):
        raise TypeError(f"warm must be a WarmStart or None, not {type(warm).__name__}")
    return warm
