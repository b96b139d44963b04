"""Algorithm 2 on small bars: monotone objective, bounds held on the output vertices."""

import numpy as np
import pytest

from bsi_icp import metrics
from bsi_icp.sv import problem as pb
from bsi_icp.sv.algorithm import algorithm2, eqc, relax
from bsi_icp.sv.solvers import get_solver
from bsi_icp.sv.spaces import Space

from step_cases import twisted_bar


CASES = [("arap", Space("none")), ("arap", Space("bsi", 1.3)), ("arap", Space("bcd", 1.5)),
         ("aaap", Space("bi", 1.4)), ("dirichlet", Space("bsi", 1.3)), ("lscm", Space("none")),
         ("l1cm", Space("bcd", 2.0))]


@pytest.mark.parametrize("energy,space", CASES, ids=[f"{e}-{s.name}" for e, s in CASES])
def test_monotone_and_bounds_hold_on_output(energy, space):
    mesh, handles = twisted_bar()
    tmpl = pb.build(mesh, energy, space, handles)
    res = algorithm2(tmpl.round, tmpl.initial_x(mesh.V), get_solver("clarabel"), max_rounds=8, eps=1e-6)
    obj = [h["objective"] for h in res.history]
    assert all(b <= a + 1e-7 * max(1, abs(a)) for a, b in zip(obj, obj[1:])), obj
    assert len(obj) >= 2
    U = tmpl.U(res.x)
    np.testing.assert_allclose(U[handles.idx], handles.targets, atol=1e-6)
    per = metrics.tet_distortion(mesh.jacobians(U))
    assert per["det"].min() > 0
    smax, smin = per["sigma_max"], per["sigma_min"]
    names = tmpl.layout.names
    tol = 1e-6
    if space.name == "bi":
        assert smax.max() <= space.k * (1 + tol) and smin.min() >= (1 - tol) / space.k
    if space.name == "bsi":
        s = res.x[names["s"]][0]
        assert smax.max() <= s * space.k * (1 + tol) and smin.min() >= s / space.k * (1 - tol)
    if space.name == "bcd":
        assert (smax / smin).max() <= space.k * (1 + tol)


def test_unconstrained_arap_is_local_global_and_decreases():
    mesh, handles = twisted_bar(angle=80)
    tmpl = pb.build(mesh, "arap", Space("none"), handles)
    res = algorithm2(tmpl.round, tmpl.initial_x(mesh.V), get_solver("direct"), max_rounds=15, eps=1e-8)
    obj = [h["objective"] for h in res.history]
    assert obj[-1] < obj[0]
    assert all(b <= a + 1e-9 for a, b in zip(obj, obj[1:]))


def test_phase_one_recovers_from_infeasible_first_rotation():
    # the far end turns 100° while bi(1.3) allows only acos(1/1.3) ≈ 40° from R = I per round
    mesh, handles = twisted_bar(nx=10, angle=100, lift=0.0)
    tmpl = pb.build(mesh, "aaap", Space("bsi", 1.3), handles)
    res = algorithm2(tmpl.round, tmpl.initial_x(mesh.V), get_solver("clarabel"), max_rounds=6)
    assert res.phase1_rounds >= 1
    U = tmpl.U(res.x)
    s = res.x[tmpl.layout.names["s"]][0]
    sig = metrics.tet_distortion(mesh.jacobians(U))
    assert sig["det"].min() > 0
    assert sig["sigma_max"].max() <= 1.3 * s * (1 + 1e-6)


def test_relax_adds_one_unknown_and_keeps_feasible_points():
    mesh, handles = twisted_bar()
    tmpl = pb.build(mesh, "aaap", Space("bi", 1.2), handles)
    prob = tmpl.round(None)
    r = relax(prob)
    assert r.N == prob.N + 1
    x = np.r_[tmpl.initial_x(mesh.V), 10.0]  # a large t makes the identity feasible for the bounds
    res = r.residuals(x)
    assert res["upper"] == 0 and res["lower"] == 0


def test_eqc_lowers_max_conformal_distortion_and_ends_below_bcd():
    mesh, handles = twisted_bar(nx=6, angle=50)
    solver = get_solver("clarabel")
    conformal = lambda U: float(metrics.tet_distortion(mesh.jacobians(U))["conformal"].max())
    U, hist, _ = eqc(lambda k: pb.build(mesh, "eqc", Space("eqc", k), handles), mesh.V, solver, conformal,
                     k0=50, max_rounds=6, max_outer=12)
    best = [h["hi"] for h in hist]
    assert all(b <= a for a, b in zip(best, best[1:]))  # the kept map only gets better
    assert all(h["measured"] < h["k"] * (1 + 1e-6) for h in hist if h["feasible"])
    assert conformal(U) == pytest.approx(hist[-1]["hi"])
    lo, hi = hist[-1]["lo"], hist[-1]["hi"]
    assert lo <= hi and all(h["k"] <= lo for h in hist if not h["feasible"] and h["outer"] > 0)
    tmpl = pb.build(mesh, "arap", Space("bcd", 3.0), handles)
    res = algorithm2(tmpl.round, tmpl.initial_x(mesh.V), solver, max_rounds=6)
    assert conformal(U) <= conformal(tmpl.U(res.x)) * (1 + 1e-3)


def test_interrupt_keeps_the_last_accepted_round_only_when_asked(interrupt_call):
    mesh, handles = twisted_bar(angle=80)
    tmpl = pb.build(mesh, "arap", Space("none"), handles)
    x0 = tmpl.initial_x(mesh.V)
    full = algorithm2(tmpl.round, x0, get_solver("direct"), max_rounds=3, eps=0.0, ftol=-np.inf)

    def stopping(at):   # a solver whose ``at``-th solve (0-based) is interrupted
        solver = get_solver("direct")
        interrupt_call(solver, "solve", at)
        return solver

    try:
        kept = algorithm2(tmpl.round, x0, stopping(3), max_rounds=15, eps=0.0, ftol=-np.inf, keep_on_interrupt=True)
    except KeyboardInterrupt:   # an escaping interrupt would stop the whole test session
        pytest.fail("algorithm2 let the interrupt through although a round had been accepted")
    assert kept.interrupted and not full.interrupted and len(kept.history) == 3
    assert np.array_equal(kept.x, full.x)
    for at, keep in ((3, False), (0, True)):   # not asked, or nothing accepted yet: it propagates
        with pytest.raises(KeyboardInterrupt):
            algorithm2(tmpl.round, x0, stopping(at), max_rounds=15, keep_on_interrupt=keep)
