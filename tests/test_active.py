"""The exact active-set backend agrees with clarabel on the full problem and certifies its output."""

import numpy as np
import pytest

from bsi_icp.sv.solvers import WarmStart, WorkingSet, get_solver
from bsi_icp.sv.solvers.active import block_slack
from bsi_icp.sv.spaces import Space

from step_cases import CASES, instance


@pytest.mark.parametrize("energy,space,hard", CASES, ids=[f"{e}-{s.name}-{'hard' if h else 'soft'}" for e, s, h in CASES])
def test_active_matches_clarabel(energy, space, hard):
    p = instance(energy, space, hard)
    ref = get_solver("clarabel").solve(p)
    res = get_solver("active").solve(p)
    assert res.certified and res.status == "solved"
    assert res.worst_violation <= 1e-9
    assert res.objective == pytest.approx(ref.objective, rel=1e-4, abs=1e-9)


def test_inactive_bounds_need_no_conic_solve():
    # a generous bound: the unconstrained minimizer already satisfies every block
    p = instance("aaap", Space("bsi", 3.0), angle=10.0)
    res = get_solver("active").solve(p)
    assert res.info.active == 0 and res.info.solves == 1
    up, lo = block_slack(p, res.x)
    assert min(up.min(), lo.min()) >= 0


def test_warm_start_reuses_the_working_set():
    p = instance("aaap", Space("bsi", 1.2))
    solver = get_solver("active")
    first = solver.solve(p)
    again = solver.solve(p, warm=first.warm)
    assert again.info.solves <= first.info.solves
    assert again.objective == pytest.approx(first.objective, rel=1e-6)


def test_dropping_a_violated_block_is_caught():
    # a tight bound with the lower LMI's rotation far from the map: the QP minimizer violates
    # blocks, which must be detected and added; the result still satisfies all of them
    p = instance("aaap", Space("bi", 1.3), angle=30.0)
    res = get_solver("active").solve(p)
    assert res.info.active > 0 and res.info.solves >= 2
    up, lo = block_slack(p, res.x)
    assert min(up.min(), lo.min()) >= -1e-9


def test_warm_seed_is_the_band_of_the_previous_solution():
    p = instance("aaap", Space("bsi", 1.2))
    solver = get_solver("active")
    first = solver.solve(p)
    warm = first.warm
    band = np.stack(block_slack(p, first.x)) < solver.settings.seed_band    # (2, m): upper, lower
    assert np.array_equal(warm.working.band, band) and warm.working.tight.sum() <= band.sum()
    # seeded with the band, the same problem again needs one relaxation, on at least the band
    again = solver.solve(p, warm=warm)
    expected = 2 * p.m if (band.sum(axis=1) > solver.settings.full_frac * p.m).any() else band.sum()
    assert again.info.solves == 1 and again.info.active >= expected
    assert again.objective == pytest.approx(first.objective, rel=1e-6)
    # a previous solution with no tight block seeds nothing, whatever its band: one sparse solve
    loose = instance("aaap", Space("bsi", 3.0), angle=10.0)
    seed = WarmStart(x=get_solver("active").solve(loose).x,
                     working=WorkingSet(m=loose.m, tight=np.zeros((2, loose.m), bool),
                                        band=np.ones((2, loose.m), bool)))
    res = solver.solve(loose, warm=seed)
    assert res.info.active == 0 and res.info.solves == 1


def test_the_working_set_holds_bounds_not_tets():
    # seeded with the bounds that bind at the minimizer (upper on some tets, lower on others),
    # one relaxation on exactly those LMIs is exact: a tet's other LMI is not brought along
    p = instance("aaap", Space("bsi", 1.2))
    ref = get_solver("clarabel").solve(p)
    seed = np.stack(block_slack(p, ref.x)) < 1e-3          # (2, m): upper, lower
    assert seed[0].any() and seed[1].any() and not (seed[0] & seed[1]).all()
    res = get_solver("active").solve(p, warm=WarmStart(working=WorkingSet(m=p.m, tight=seed, band=seed)))
    assert res.info.solves == 1
    assert np.array_equal(res.warm.working.active, seed)
    assert res.info.active == seed.sum() < np.any(seed, axis=0).sum() * 2
    assert res.certified
    assert res.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-9)


def test_turned_rotations_start_the_interior_point_further_inside():
    from bsi_icp.sv.solvers.ipm import IPMSolver
    from bsi_icp.sv.solvers.ipm_start import mean_turn, start_shift

    p = instance("aaap", Space("bsi", 1.2))
    R = p.rotations()[p.lower.idx]
    th = 0.5
    Rz = np.array([[np.cos(th), -np.sin(th), 0], [np.sin(th), np.cos(th), 0], [0, 0, 1]])
    assert mean_turn(p, R) == pytest.approx(0.0, abs=1e-7)
    assert mean_turn(p, R @ Rz) == pytest.approx(th, rel=1e-9)
    assert mean_turn(p, None) == 0.0 and mean_turn(p, R[:3]) == 0.0  # other blocks: unknown
    x = np.zeros(p.N)
    assert start_shift(None, 0.3, p, WarmStart(x=x, R=R), True) == 1e-2
    assert start_shift(None, 0.3, p, WarmStart(x=x, R=R @ Rz), True) == 0.5
    assert start_shift(None, 0.3, p, WarmStart(x=x, R=R, start_shift=0.3), True) == 0.3
    assert start_shift(None, 0.3, p, WarmStart(), False) == 0.5
    assert start_shift(0.2, 0.3, p, WarmStart(x=x, R=R), True) == 0.2
    res = IPMSolver().solve(p, warm=WarmStart(x=get_solver("clarabel").solve(p).x, R=R @ Rz))
    assert res.certified


def test_a_second_relaxation_starts_at_the_first_ones_iterate(monkeypatch):
    from bsi_icp.sv.solvers.active import ActiveSetSolver

    p = instance("aaap", Space("bsi", 1.2))
    ref = get_solver("clarabel").solve(p)
    sl = np.stack(block_slack(p, ref.x))
    band = sl < 5e-2
    for r in range(2):    # the seed misses the 3 tightest bounds of each kind: two relaxations
        near = np.flatnonzero(band[r])
        band[r, near[np.argsort(sl[r, near])[:3]]] = False
    solver = ActiveSetSolver()
    seen = []
    inner = solver.inner.solve

    def spy(q, warm=None):
        res = inner(q, warm=warm)
        seen.append((warm, res.info.state_start))
        return res

    monkeypatch.setattr(solver.inner, "solve", spy)
    res = solver.solve(p, warm=WarmStart(working=WorkingSet(m=p.m, tight=band, band=band)))
    assert len(seen) >= 2
    assert seen[0][0].keep_state and seen[0][1] is False
    assert seen[1][0].state is not None and seen[1][1] is True
    assert res.certified
    assert res.objective == pytest.approx(ref.objective, rel=1e-6, abs=1e-9)


def test_the_one_extra_refit_in_closed_form_equals_the_qp():
    import clarabel
    import scipy.sparse as sp

    from bsi_icp.sv.solvers.active import _interval_qp

    rng = np.random.default_rng(3)
    for trial in range(40):
        r = 30
        g = rng.normal(size=r) * (rng.random(r) > 0.1)
        h = rng.normal(size=r) + 3.0
        p = float(rng.random() * (trial % 3 != 0))          # some with a linear objective only
        q = float(rng.normal())
        e = _interval_qp(p, q, g, h, 0.0)
        st = clarabel.DefaultSettings()
        st.verbose = False
        sol = clarabel.DefaultSolver(sp.csc_matrix([[p]]), np.array([q]), sp.csc_matrix(g[:, None]), h,
                                     [clarabel.NonnegativeConeT(r)], st).solve()
        if str(sol.status) not in ("Solved", "AlmostSolved"):
            assert e is None
            continue
        assert e is not None and np.all(g * e <= h + 1e-12)
        obj = lambda t: 0.5 * p * t * t + q * t
        assert obj(e) <= obj(sol.x[0]) + 1e-7 * (1 + abs(obj(e)))
    # an empty interval, and an objective unbounded on it
    assert _interval_qp(1.0, 0.0, np.array([1.0, -1.0]), np.array([-1.0, -1.0]), 0.0) is None
    assert _interval_qp(0.0, 1.0, np.array([1.0]), np.array([1.0]), 0.0) is None


@pytest.mark.parametrize("space", [Space("bsi", 1.2), Space("bi", 1.3)])
def test_each_relaxation_measures_the_blocks_once_for_its_minimizer_and_its_refit(monkeypatch, space):
    # the blocks A_j depend on U alone, so the re-fit of the extras (bsi's scale) keeps the
    # measures of the relaxation's minimizer, and the certificate takes them too
    from bsi_icp.sv.step import StepProblem

    p = instance("aaap", space)
    solver = get_solver("active")
    first = solver.solve(p)
    calls = []
    measure = StepProblem.block_measures
    monkeypatch.setattr(StepProblem, "block_measures",
                        lambda self, x: calls.append(self is p) or measure(self, x))
    again = solver.solve(p, warm=first.warm)
    # the seed at the warm x, then one per relaxation (the full problem's only)
    assert sum(calls) == 1 + again.info.solves
    assert again.certificate.certified
    assert again.objective == pytest.approx(first.objective, rel=1e-6)
