"""The interface every step-problem backend implements, and the types they exchange.

A backend is a :class:`StepSolver`: ``solve(problem, warm=None) -> StepResult``. It returns x
(N,) with its :class:`~bsi_icp.sv.step.StepCertificate` measured from x, the
:class:`~bsi_icp.sv.step.WarmStart` that the next round's solve may start from, and its
diagnostics as a :class:`~bsi_icp.sv.step.SolveInfo` (a backend's own subclass). These types
live in the core (:mod:`bsi_icp.sv.step`), so that Algorithm 2 uses them without importing a
backend; they are re-exported here. Settings are one frozen dataclass per backend
(``IPMSettings``, ``ActiveSettings``, …), passed whole or overridden by name:
``IPMSolver(opt_tol=1e-3)`` is ``IPMSolver(IPMSettings(opt_tol=1e-3))``.
"""

from __future__ import annotations

import dataclasses
from typing import Protocol, runtime_checkable

from ...errors import ConfigError
from ..step import SolveInfo, StepProblem, StepResult, WarmStart, WorkingSet  # noqa: F401


@runtime_checkable
class StepSolver(Protocol):
    """A backend for :class:`~bsi_icp.sv.step.StepProblem`.

    ``solve`` returns the minimizer with its certificate measured from x; ``status`` is
    "solved" only for a certified x. It raises :class:`~bsi_icp.errors.InfeasibleError` when
    the problem has no feasible point and :class:`~bsi_icp.errors.SolverError` when it failed.
    """

    name: str

    def solve(self, problem: StepProblem, warm: WarmStart | None = None) -> StepResult: ...

    @property
    def exact(self) -> "StepSolver | None":
        """The backend that solves again a problem whose result this one could not certify
        (Algorithm 2 does), or None."""
        ...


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
