"""The two exact backends (clarabel, assembled by hand; cvxpy, modelled) on the same StepProblem.

Every energy × space on a small bar with hard and soft handles, and rotations R ≠ I from a
twisted initial map. Also: clarabel's and cvxpy's LMI assembly against sets.upper_lmi /
lower_lmi, clarabel's solution against problem.residuals, and the error statuses.
"""

import dataclasses
import warnings

import numpy as np
import pytest
import scipy.sparse as sp

from bsi_icp.errors import InfeasibleError, SolverError
from bsi_icp.mesh.generate import bar
from bsi_icp.sv import problem as pb
from bsi_icp.sv import sets
from bsi_icp.sv.polar import closest_rotation
from bsi_icp.sv.solvers.clarabel import ClarabelSolver, lmi_rows, svec_index
from bsi_icp.sv.solvers.cvxpy import CvxpySolver, lmi_affine
from bsi_icp.sv.spaces import Space
from bsi_icp.mesh.tetmesh import TetMesh

L = 6.0


def twist(V, angle):
    """Rotate each vertex about the bar's long axis (x) by angle·x/L, then shift by x/L·(0, 0.5, 0.3)."""
    a = angle * V[:, 0] / L
    c, s = np.cos(a), np.sin(a)
    y0, z0 = V[:, 1] - 1.0, V[:, 2] - 1.0
    U = np.c_[V[:, 0], 1.0 + c * y0 - s * z0, 1.0 + s * y0 + c * z0]
    return U + (V[:, :1] / L) * np.array([0.0, 0.5, 0.3])


@pytest.fixture(scope="module")
def setup():
    V, T = bar(6, 2, 2)
    mesh = TetMesh(V, T)
    fixed = np.flatnonzero(V[:, 0] <= 0.0)
    moved = np.flatnonzero(V[:, 0] >= L)
    stretch = np.c_[V[:, 0] * 0.9 / L, np.zeros((len(V), 2))]  # 15% longer: the bounds bite
    U0 = twist(V, np.deg2rad(60)) + stretch  # initial guess, rotations up to 60° from I
    target = U0[moved]
    R = closest_rotation(mesh.jacobians(U0))
    return mesh, fixed, moved, target, R


def make(setup, energy, space, hard):
    mesh, fixed, moved, target, R = setup
    idx = np.r_[fixed, moved]
    h = pb.Handles(idx, np.r_[mesh.V[fixed], target], hard=hard, weight=100.0)
    return pb.build(mesh, energy, space, h).round(R)


def solve_both(prob):
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        a = ClarabelSolver().solve(prob)
        b = CvxpySolver().solve(prob)
    return a, b


# the smallest k (to 0.05) that are feasible with hard handles: some bounds are active there
SPACES = [Space("none"), Space("bi", 1.25), Space("bsi", 1.2), Space("bcd", 1.4)]
CASES = [(e, s, h) for e in ("arap", "aaap", "dirichlet", "lscm", "l1cm") for s in SPACES
         for h in (True, False)]


@pytest.mark.parametrize("energy,space,hard", CASES,
                         ids=[f"{e}-{s.name}-{'hard' if h else 'soft'}" for e, s, h in CASES])
def test_backends_agree(setup, energy, space, hard):
    prob = make(setup, energy, space, hard)
    a, b = solve_both(prob)
    scale = max(1.0, abs(a.objective))
    assert abs(a.objective - b.objective) <= 1e-5 * scale, (a.objective, b.objective)
    # clarabel's assembly is right: its minimizer satisfies the problem measured from x
    r = prob.residuals(a.x)
    assert max(r["eq"], r["ineq"], r["upper"], r["lower"]) <= 1e-6, r
    if prob.lower is not None:
        assert r["sigma_lower"] <= 1e-6 and r["min_det"] > 0
    assert prob.worst_violation(b.x) <= 1e-6
    if space.name != "none" and energy == "arap" and hard:  # the space bounds are active
        sv = np.linalg.svd(prob.blocks(a.x), compute_uv=False)
        assert np.any(sv[:, 0] >= prob.upper.values(a.x) * (1 - 1e-5)) or \
            np.any(sv[:, -1] <= prob.lower.values(a.x) * (1 + 1e-5))
    if space.name == "bsi":  # the global scale s is free and positive in both
        assert a.x[prob.names["s"]][0] > 0 and b.x[prob.names["s"]][0] > 0
    assert a.build_s >= 0 and a.solve_s > 0 and b.build_s > 0 and b.solve_s > 0


@pytest.mark.parametrize("k", [3.0, 1.5])
def test_backends_agree_eqc_feasibility(setup, k):
    mesh, fixed, moved, target, R = setup
    h = pb.Handles(np.r_[fixed, moved], np.r_[mesh.V[fixed], target], hard=True)
    prob = pb.build(mesh, "eqc", Space("eqc", k), h).round(R)
    a, b = solve_both(prob)
    assert abs(a.objective - b.objective) <= 1e-5 * max(1.0, abs(a.objective))
    assert prob.worst_violation(a.x) <= 1e-6
    tau = a.x[prob.names["tau"]][0]
    A = prob.blocks(a.x)
    s = np.linalg.svd(A, compute_uv=False)
    gam = a.x[prob.names["gamma"]]
    assert np.all(s[:, 0] <= k * gam + tau + 1e-6 * np.maximum(1, k * gam + tau))


def test_bcd_per_tet_gamma_is_a_variable(setup):
    """bcd: the γ_j differ across tets and bound σmin from below; backends agree on them."""
    prob = make(setup, "arap", Space("bcd", 2.0), True)
    a, b = solve_both(prob)
    ga, gb = a.x[prob.names["gamma"]], b.x[prob.names["gamma"]]
    assert len(ga) == prob.m and np.ptp(ga) > 1e-3
    s = np.linalg.svd(prob.blocks(a.x), compute_uv=False)
    assert np.all(s[:, -1] >= ga - 1e-6) and np.all(s[:, 0] <= 2.0 * ga + 1e-6)
    # the energy is not strictly convex in γ_j, so compare the bound they imply, σmax/σmin ≤ 2
    sb = np.linalg.svd(prob.blocks(b.x), compute_uv=False)
    assert np.all(sb[:, 0] <= 2.0 * sb[:, -1] * (1 + 1e-5))
    assert np.all(sb[:, -1] >= gb - 1e-6) and np.all(sb[:, 0] <= 2.0 * gb + 1e-6)


def _svec(M):
    r, c, s = svec_index(M.shape[-1])
    return (M[:, r, c] * s).ravel()


@pytest.mark.parametrize("space", [Space("bsi", 1.5), Space("bcd", 2.0)], ids=["bsi", "bcd"])
def test_lmi_assembly_matches_sets(setup, space):
    """b − A x from clarabel and K x + k0 from cvxpy are the LMI matrices of sets, at random x."""
    prob = make(setup, "arap", space, True)
    rng = np.random.default_rng(0)
    x = rng.standard_normal(prob.N)
    A = prob.blocks(x)
    M_up = sets.upper_lmi(A[prob.upper.idx], prob.upper.values(x))
    M_lo = sets.lower_lmi(A[prob.lower.idx], prob.rotations()[prob.lower.idx], prob.lower.values(x))
    Ab, bb, cones = lmi_rows(prob)
    np.testing.assert_allclose(bb[0] - Ab[0] @ x, _svec(M_up), atol=1e-12)
    np.testing.assert_allclose(bb[1] - Ab[1] @ x, _svec(M_lo), atol=1e-12)
    K, k0, s = lmi_affine(prob, prob.upper, "upper")
    np.testing.assert_allclose((K @ x + k0).reshape(-1, s, s), M_up, atol=1e-12)
    K, k0, s = lmi_affine(prob, prob.lower, "lower")
    np.testing.assert_allclose((K @ x + k0).reshape(-1, s, s), M_lo, atol=1e-12)


def test_statuses_raise(setup):
    mesh, fixed, moved, target, R = setup
    # bi(1.05) cannot reach a 60° twist with moved ends: infeasible
    h = pb.Handles(np.r_[fixed, moved], np.r_[mesh.V[fixed], 1.5 * target], hard=True)
    prob = pb.build(mesh, "arap", Space("bi", 1.05), h).round(R)
    for solver in (ClarabelSolver(), CvxpySolver()):
        with pytest.raises(InfeasibleError):
            solver.solve(prob)
    # unbounded (linear objective, no constraints): a SolverError that names the status, not
    # an "infeasible" one
    N = 4
    unb = dataclasses.replace(prob, P=sp.csc_matrix((N, N)), q=np.ones(N), J=sp.csr_matrix((0, N)),
                              upper=None, lower=None, Aeq=None, beq=None, Ain=None, bin=None, R=None)
    with pytest.raises(SolverError) as e1:
        ClarabelSolver().solve(unb)
    assert not isinstance(e1.value, InfeasibleError) and "DualInfeasible" in str(e1.value)
    with pytest.raises(SolverError) as e2:
        CvxpySolver().solve(unb)
    assert not isinstance(e2.value, InfeasibleError) and "unbounded" in str(e2.value)
    # an iteration cap gives a named status, never a half-solved x
    with pytest.raises(SolverError, match="MaxIterations"):
        ClarabelSolver(max_iter=3).solve(make(setup, "arap", Space("bsi", 1.5), True))


def test_lscm_almost_solved_is_reported_not_silent():
    """The degenerate lscm instance (bar(10,3,3), hard handles, none, R = I): Clarabel stalls at
    a ~1e-7 gap. It is accepted only with status 'almost_solved', a warning, and a measured
    violation ≤ 1e-6; with almost_tol=0 it raises."""
    from scipy.spatial.transform import Rotation

    V, T = bar(10, 3, 3)
    mesh = TetMesh(V, T)
    a, b = np.flatnonzero(V[:, 0] <= 2), np.flatnonzero(V[:, 0] >= 10)
    Rt = Rotation.from_euler("xy", [70, 45], degrees=True).as_matrix()
    c = V[b].mean(0)
    h = pb.Handles(np.r_[a, b], np.r_[V[a], (V[b] - c) @ Rt.T + c + [-2.0, 3.0, 1.0]], hard=True)
    prob = pb.build(mesh, "lscm", Space("none"), h).round(np.tile(np.eye(3), (mesh.m, 1, 1)))
    try:
        with pytest.warns(UserWarning, match="AlmostSolved"):
            res = ClarabelSolver().solve(prob)
    except pytest.fail.Exception:
        pytest.skip("this Clarabel build solves the instance to full accuracy")
    assert res.status == "almost_solved" and res.info.gap <= 1e-6
    assert prob.worst_violation(res.x) <= 1e-6
    ref = ClarabelSolver(tol=1e-7).solve(prob)
    assert abs(res.objective - ref.objective) <= 1e-6 * max(1.0, abs(ref.objective))
    with pytest.raises(SolverError, match="AlmostSolved"):
        ClarabelSolver(almost_tol=0).solve(prob)
