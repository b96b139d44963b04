"""The deformation step of each ICP method, as one object per method (like Open3D's
``TransformationEstimation``): the loop in :mod:`bsi_icp.registration.icp` is the same for both
and asks the method for its schedule, its step problem, its certificate and its stopping rule.

  bsi        minimize λ_f f_fit + λ_s aaap  subject to k-bsi,  k⁽ⁿ⁾ = min(1 + (n+1)Δ, k_max),
             rounds of Algorithm 2 with the configured backend, each solve to the optimality gap
             ``step_gap``; the result carries a scale s.
  baseline   minimize λ_f f_fit + λ_s aaap + λ_r arap,  λ_r⁽ⁿ⁾ = max(λ_r^max / δⁿ, λ_r^min),
             local/global ARAP rounds (Algorithm 2 with no bounds, the direct solver).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

from ..sv import problem as pb
from ..sv.solvers import get_solver
from ..sv.spaces import Space
from ..sv.step import Quadratic
from .config import RegistrationConfig

# the backends whose interior point takes ``step_gap`` as its opt_tol
STEP_GAP_SOLVERS = ("ipm", "active", "active:ipm")
# the dual residual a step's interior point stops at, relative to ``step_gap``
STEP_DUAL = 1e-2


@dataclass(frozen=True)
class Stage:
    """The schedule's values at one ICP iteration: the bound k (bsi) and the arap weight λ_r (baseline)."""

    k: float
    lambda_r: float


class Estimation(Protocol):
    """What the ICP loop asks of a method (see :class:`BsiEstimation` for each call's meaning)."""

    name: str

    def solver(self, cfg: RegistrationConfig): ...

    def schedule(self, cfg: RegistrationConfig, n: int) -> float: ...

    def stage(self, cfg: RegistrationConfig, n: int, last: Stage) -> Stage: ...

    def template(self, cage, extra: Quadratic, cfg: RegistrationConfig, stage: Stage) -> pb.SimplicialProblem: ...

    def certificate(self, res) -> dict: ...

    def at_end_of_schedule(self, cfg: RegistrationConfig, stage: Stage) -> bool: ...

    def distortion_scale(self, scale: float) -> float | None: ...

    def entry(self, stage: Stage, scale: float) -> dict: ...

    def final(self, stage: Stage) -> dict: ...


class BsiEstimation:
    """bsi-ICP: the k-bsi space with a growing bound k."""

    name = "bsi"

    def solver(self, cfg: RegistrationConfig):
        """The step backend: the configured one (it must handle the bounds), its interior point
        stopped at the relative gap ``cfg.step_gap`` and the relative dual residual
        ``STEP_DUAL × step_gap`` where it is ours (ipm, active). The primal residual keeps the
        solver's own tolerance, which the bounds' margin is sized for."""
        if cfg.solver in STEP_GAP_SOLVERS:
            return get_solver(cfg.solver, opt_tol=cfg.step_gap, dual_tol=STEP_DUAL * cfg.step_gap)
        return get_solver(cfg.solver)

    def schedule(self, cfg: RegistrationConfig, n: int) -> float:
        """k⁽ⁿ⁾ = 1 + (n+1)Δ at ICP iteration n = 0, 1, … (k = 1, a similarity, is the alignment
        that precedes the loop), capped at k_max."""
        return float(min(1.0 + (n + 1) * cfg.delta, cfg.k_max))

    def stage(self, cfg: RegistrationConfig, n: int, last: Stage) -> Stage:
        """The stage of iteration n: this method's value from the schedule, the other kept from ``last``."""
        return Stage(self.schedule(cfg, n), last.lambda_r)

    def template(self, cage, extra: Quadratic, cfg: RegistrationConfig, stage: Stage,
                 k_tet=None) -> pb.SimplicialProblem:
        """The step problem on the cage: energy, space and the fit quadratic ``extra`` over
        U.ravel(); ``k_tet (m,)`` tightens the bound of single tets (fold repair)."""
        return pb.build(cage, "aaap", Space("bsi", stage.k, k_tet=k_tet), extra=extra,
                        weights={"aaap": cfg.lambda_smooth})

    def certificate(self, res) -> dict:
        """The residuals of the bounds at the step's result, recomputed from it."""
        return res.problem.residuals(res.x)

    def at_end_of_schedule(self, cfg: RegistrationConfig, stage: Stage) -> bool:
        """True once the schedule stops changing (the loop may then stop on a flat fit)."""
        return stage.k >= cfg.k_max

    def distortion_scale(self, scale: float) -> float | None:
        """The scale distortion is measured against: the optimized s."""
        return scale

    def entry(self, stage: Stage, scale: float) -> dict:
        """The method's fields of a history entry."""
        return {"k": stage.k, "scale": scale}

    def final(self, stage: Stage) -> dict:
        """The method's fields of the final metrics."""
        return {"k_final": float(stage.k), "lambda_r_final": None}


class BaselineEstimation:
    """The ARAP-regularized baseline: no bounds, a shrinking arap weight λ_r."""

    name = "baseline"

    def solver(self, cfg: RegistrationConfig):
        return get_solver("direct")

    def schedule(self, cfg: RegistrationConfig, n: int) -> float:
        """λ_r⁽ⁿ⁾ = max(λ_r^max / δ_rⁿ, λ_r^min) at ICP iteration n = 0, 1, …"""
        return float(max(cfg.lambda_r_max / cfg.delta_r ** n, cfg.lambda_r_min))

    def stage(self, cfg: RegistrationConfig, n: int, last: Stage) -> Stage:
        return Stage(last.k, self.schedule(cfg, n))

    def template(self, cage, extra: Quadratic, cfg: RegistrationConfig, stage: Stage) -> pb.SimplicialProblem:
        return pb.build(cage, "arap", Space("none"), extra=extra,
                        weights={"aaap": cfg.lambda_smooth, "arap": stage.lambda_r})

    def certificate(self, res) -> dict:
        return {}

    def at_end_of_schedule(self, cfg: RegistrationConfig, stage: Stage) -> bool:
        return stage.lambda_r <= cfg.lambda_r_min

    def distortion_scale(self, scale: float) -> float | None:
        """None: distortion is measured against the map's own volume scale."""
        return None

    def entry(self, stage: Stage, scale: float) -> dict:
        return {"lambda_r": stage.lambda_r}

    def final(self, stage: Stage) -> dict:
        return {"k_final": None, "lambda_r_final": float(stage.lambda_r)}


ESTIMATIONS = {"bsi": BsiEstimation(), "baseline": BaselineEstimation()}


def estimation(method: str) -> Estimation:
    """The estimation object of ``method`` (a RegistrationConfig.method value)."""
    return ESTIMATIONS[method]


def schedule_end(cfg: RegistrationConfig) -> int:
    """The first ICP iteration whose stage is the schedule's last (bsi: k = k_max; baseline:
    λ_r = λ_r^min), or ``cfg.iterations`` if none is. The automatic landmarks are trimmed from
    there, once the map has all its freedom to follow the consistent ones (on the camel
    gallop the legs' landmarks are far from reach at k = 1.4)."""
    est = estimation(cfg.method)
    n, stage = 0, Stage(1.0, cfg.lambda_r_max)
    while n < cfg.iterations and not est.at_end_of_schedule(cfg, est.stage(cfg, n, stage)):
        n += 1
    return n
