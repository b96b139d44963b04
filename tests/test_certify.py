"""Every backend certifies its x against the step's bounds; Algorithm 2 acts on a failed certificate."""

import dataclasses

import numpy as np
import pytest

from bsi_icp.sv import problem as pb
from bsi_icp.sv.algorithm import algorithm2
from bsi_icp.sv.solvers import StepSolver, get_solver
from bsi_icp.sv.spaces import Space
from bsi_icp.sv.step import StepResult, certify

from step_cases import instance, twisted_bar

BACKENDS = ["active", "ipm", "clarabel", "admm", "cvxpy", "active:clarabel"]


def twisted(k: float = 1.3, nx: int = 6, angle: float = 60.0):
    """A bar twisted by its end handles (hard): a round template and the rest mesh."""
    mesh, handles = twisted_bar(nx, angle, lift=1.0)
    return pb.build(mesh, "arap", Space("bsi", k), handles), mesh


@pytest.mark.parametrize("name", BACKENDS)
def test_every_backend_is_a_step_solver_whose_certificate_is_measured_from_x(name):
    p = instance("aaap", Space("bsi", 1.2))
    solver = get_solver(name)
    assert isinstance(solver, StepSolver)
    res = solver.solve(p)
    again = certify(p, res.x, res.certificate.tol)
    assert res.certificate == again
    assert res.certified and res.status == "solved"
    assert res.worst_violation <= res.certificate.tol


def test_a_result_whose_x_violates_a_bound_is_never_solved():
    p = instance("aaap", Space("bsi", 1.2))
    good = get_solver("clarabel").solve(p)
    x = good.x.copy()
    x[p.names["U"]] *= 1.5                      # every tet stretched: σmax above kΓ
    cert = certify(p, x)
    assert cert.upper > 1e-3 and not cert.certified
    res = StepResult(x=x, objective=p.objective(x), status="solved", backend="forged", certificate=cert)
    assert res.status == "uncertified" and not res.certified
    # a folded tet fails the certificate through det ≤ 0 even with loose residual tolerances
    y = good.x.copy()
    U = y[p.names["U"]].reshape(-1, 3)
    U[:, 2] *= -1.0
    assert certify(p, y, tol=1e9).min_det < 0 and not certify(p, y, tol=1e9).certified


class Violating:
    """A backend that reports "solved" for an x it moved outside the bounds, as the exact
    backends did before they checked x; it counts its solves."""

    name = "violating"

    def __init__(self):
        self.inner, self.calls = get_solver("clarabel"), 0

    def solve(self, problem, warm=None):
        self.calls += 1
        res = self.inner.solve(problem, warm)
        x = res.x.copy()
        x[problem.names["U"]] *= 1.2
        return StepResult(x=x, objective=problem.objective(x), status="solved", backend=self.name,
                          certificate=certify(problem, x))


def test_an_uncertified_round_is_solved_again_by_the_exact_backend(monkeypatch):
    tmpl, mesh = twisted()
    solver = get_solver("active")
    calls = []
    real = solver.solve

    def forged(problem, warm=None):
        # the round's result as computed, with its certificate replaced by a failing one
        res = real(problem, warm)
        calls.append(res)
        return dataclasses.replace(res, status="solved", certificate=dataclasses.replace(res.certificate, upper=1.0))

    monkeypatch.setattr(solver, "solve", forged)
    res = algorithm2(tmpl.round, tmpl.initial_x(mesh.V), solver, max_rounds=3, eps=0.0, ftol=-np.inf)
    assert len(calls) == 3
    assert all(h["resolved"] and h["certified"] and h["accepted"] for h in res.history)
    assert all(h["backend"] == "active>clarabel" for h in res.history)
    assert res.certified and res.failed_round is None
    assert certify(res.problem, res.x, res.certificate.tol).certified


def test_a_round_uncertified_after_the_resolve_ends_the_run_with_the_last_certified_x():
    tmpl, mesh = twisted()
    x0 = tmpl.initial_x(mesh.V)

    class FailsFromRound:
        """``active`` for phase I and the first ``ok`` rounds, then an x outside the bounds."""

        name = "fails"

        def __init__(self, ok):
            self.ok, self.calls, self.good, self.bad = ok, 0, get_solver("active"), Violating()
            self.last_good = None

        @property
        def phase1(self):
            return self.good.phase1

        def solve(self, problem, warm=None):
            if self.calls < self.ok:
                res = self.good.solve(problem, warm)   # an infeasible first round raises: not counted
                self.calls += 1
                self.last_good = res.x
                return res
            return self.bad.solve(problem, warm)

    bad = FailsFromRound(ok=1)
    res = algorithm2(tmpl.round, x0, bad, max_rounds=4, eps=0.0, ftol=-np.inf, exact=Violating())
    assert [h["accepted"] for h in res.history] == [True, False]
    assert res.history[0]["certified"]
    assert not res.history[1]["certified"] and res.history[1]["resolved"]
    assert res.failed_round == 1
    # the returned x is round 0's, certified
    np.testing.assert_array_equal(res.x, bad.last_good)
    assert res.certified
    # failing from the first round with an uncertified start: marked uncertified
    far = x0.copy()
    far[tmpl.layout.names["U"]] *= 1.5
    res0 = algorithm2(tmpl.round, far, FailsFromRound(ok=0), max_rounds=3, eps=0.0, exact=Violating())
    assert res0.failed_round == 0 and not res0.certified
    assert not res0.history[0]["accepted"]


def test_default_backend_bound_holds_and_binds():
    """``active`` on the twisted bar: max scaled distortion max(σ1/s, s/σ3) ≤ k, within 1e-3
    of k (the bound is active), no flipped tet, measured from the returned map."""
    from bsi_icp import metrics

    k = 1.3
    tmpl, mesh = twisted(k)
    # each round's convex set lies inside the bound; as its frames converge the bound binds
    # (max 1.2965 after 5 rounds, 1.29999 after 20)
    res = algorithm2(tmpl.round, tmpl.initial_x(mesh.V), get_solver("active"), max_rounds=20, eps=1e-6)
    assert res.certified and all(h["backend"] == "active" for h in res.history)
    s = float(res.x[tmpl.layout.names["s"]][0])
    per = metrics.tet_distortion(mesh.jacobians(tmpl.U(res.x)), s)
    worst = float(per["scaled_isometric"].max())
    assert per["flipped"].sum() == 0
    assert worst <= k * (1 + 1e-6)
    assert worst >= k - 1e-3
    # the same check on the step problem's own blocks
    r = res.problem.residuals(res.x)
    assert max(r["upper"], r["lower"], r["sigma_lower"]) <= 1e-9 and r["min_det"] > 0


def test_settings_are_typed_and_names_are_checked():
    from bsi_icp.errors import ConfigError
    from bsi_icp.sv.solvers.ipm import IPMSettings, IPMSolver

    s = IPMSolver(IPMSettings(opt_tol=1e-3), tol=1e-7)
    assert s.settings == IPMSettings(opt_tol=1e-3, tol=1e-7)
    assert get_solver("ipm", opt_tol=1e-3).settings.opt_tol == 1e-3
    with pytest.raises(ConfigError, match="unknown IPMSettings field"):
        IPMSolver(opt_tl=1e-3)
    assert get_solver("active:clarabel").inner.name == "clarabel"
    assert get_solver("cvxpy:SCS").settings.solver == "SCS"
