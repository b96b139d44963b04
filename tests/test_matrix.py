"""Algorithm 1 (sv.matrix): the paper's toy problem (1) against its closed form, phase I,
monotonicity, other functionals, errors."""

import cvxpy as cp
import numpy as np
import pytest

from bsi_icp.errors import ConfigError, InfeasibleError
from bsi_icp.sv import sets
from bsi_icp.sv.matrix import algorithm1, toy_problem, toy_solution

TIGHT: dict = {}  # cvxpy's Clarabel defaults (1e-8); tighter ones end "inaccurate" on these degenerate SDPs


def monotone(history, tol=1e-7):
    f = np.array([h["objective"] for h in history])
    return np.all(np.diff(f) <= tol * np.maximum(1.0, np.abs(f[:-1])))


@pytest.mark.parametrize("n", [2, 3, 5])
def test_toy_problem_matches_closed_form(n):
    """min ‖A − B‖² s.t. 1/Γ ≤ σmin, σmax ≤ Γ, det ≥ 0: the signed-SVD clamp (also det B < 0)."""
    rng = np.random.default_rng(n)
    Gamma = 1.5
    signs = set()
    for trial in range(4):
        B = rng.standard_normal((n, n)) * 1.5
        signs.add(np.sign(np.linalg.det(B)))
        res = toy_problem(B, Gamma, solver_opts=TIGHT, max_iter=300)  # linear rate, ≤ ~120 seen
        ref = toy_solution(B, Gamma)
        f_ref = np.sum((ref - B) ** 2)
        assert res.converged
        assert monotone(res.history)
        assert abs(res.objective - f_ref) <= 1e-6 * max(1.0, f_ref)
        np.testing.assert_allclose(res.A, ref, atol=1e-4)
        s = np.linalg.svd(res.A, compute_uv=False)
        assert s[-1] >= 1 / Gamma - 1e-7 and s[0] <= Gamma + 1e-7 and np.linalg.det(res.A) > 0
    assert signs == {-1.0, 1.0}


def test_toy_closed_form_is_optimal_against_feasible_samples():
    """The reference itself: no sampled feasible matrix is closer to B."""
    rng = np.random.default_rng(5)
    B = np.diag([3.0, 0.2, -1.0]) @ np.linalg.qr(rng.standard_normal((3, 3)))[0]
    ref = toy_solution(B, 2.0)
    d_ref = np.sum((ref - B) ** 2)
    s = np.linalg.svd(ref, compute_uv=False)
    assert s[-1] >= 0.5 - 1e-12 and s[0] <= 2 + 1e-12 and np.linalg.det(ref) > 0
    X = ref + 0.3 * rng.standard_normal((20000, 3, 3))
    sx = np.linalg.svd(X, compute_uv=False)
    ok = (sx[:, -1] >= 0.5) & (sx[:, 0] <= 2) & (np.linalg.det(X) > 0)
    assert ok.sum() > 1000
    assert np.all(np.sum((X[ok] - B) ** 2, axis=(1, 2)) >= d_ref - 1e-12)


def test_phase_one_from_an_infeasible_rotation():
    """A ball constraint around I with A0 a half-turn: R0 C_γ misses the ball, phase I finds it."""
    n = 3
    A0 = np.diag([-1.0, -1.0, 1.0])  # rotation by π about z
    target = np.diag([2.0, 1.0, 0.5])
    res = algorithm1(lambda A, g, G: cp.sum_squares(A - target) + G - g,
                     [lambda A, g, G: cp.norm(A - np.eye(n), "fro") - 0.4, lambda A, g, G: 0.7 - g],
                     n=n, A0=A0, solver_opts=TIGHT)
    assert res.phase1_iterations >= 1
    assert res.converged and monotone(res.history)
    assert np.linalg.norm(res.A - np.eye(n)) <= 0.4 + 1e-7
    s = np.linalg.svd(res.A, compute_uv=False)
    assert s[-1] >= res.gamma - 1e-7 and s[0] <= res.Gamma + 1e-7 and np.linalg.det(res.A) > 0
    with pytest.raises(InfeasibleError):
        algorithm1(lambda A, g, G: cp.sum_squares(A), [lambda A, g, G: cp.norm(A - np.eye(n), "fro") - 0.4],
                   n=n, A0=A0, phase1=False)


def test_infeasible_constraints_raise():
    with pytest.raises(InfeasibleError):
        algorithm1(lambda A, g, G: cp.sum_squares(A), [lambda A, g, G: cp.norm(A, "fro") - 0.1,
                                                       lambda A, g, G: 0.5 - g], n=2)


def test_singular_value_functional_conformal():
    """f = Γ − γ (l1 conformal distortion) near a target: A lands in I_γ with the bounds tight."""
    rng = np.random.default_rng(1)
    B = rng.standard_normal((3, 3))
    res = algorithm1(lambda A, g, G: 10 * cp.sum_squares(A - B) + G - g, n=3, A0=np.eye(3), solver_opts=TIGHT)
    assert res.converged and monotone(res.history)
    s = np.linalg.svd(res.A, compute_uv=False)
    # monotonicity of f in (γ, Γ) makes the bounds tight at the optimum
    assert abs(res.Gamma - s[0]) < 1e-5 and res.gamma <= s[-1] + 1e-7
    assert np.linalg.det(res.A) >= 0
    # the final A is in the convex piece of its own rotation
    assert sets.in_I_lower(res.A, res.gamma, tol=1e-7) and sets.in_upper(res.A, res.Gamma, tol=1e-7)


def test_bad_callables():
    with pytest.raises(ConfigError):
        algorithm1(lambda A, g, G: 3.0, n=2)
    with pytest.raises(ConfigError):
        algorithm1(lambda A, g, G: -cp.sum_squares(A), n=2)  # concave objective
    with pytest.raises(ConfigError):
        algorithm1(lambda A, g, G: cp.sum_squares(A), n=2, A0=np.eye(3))
