"""Theorems 1, 2, Lemma 1 numerically; membership; projections against cvxpy + Clarabel SDPs."""

import cvxpy as cp
import numpy as np
import pytest

from bsi_icp.sv import sets
from bsi_icp.sv.polar import polar

# Reference SDPs at 1e-12: the projections are degenerate at the clamped values (coalescing
# singular values / eigenvalues), where an interior point's minimizer error is ~√gap; at 1e-10
# it is ~5e-6, at 1e-12 ~3e-7. Clarabel may then call its answer "inaccurate"; the tests also
# certify the closed form independently (feasible, and objective ≤ the SDP's).
TIGHT = dict(tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12, max_iter=500)


def random_rotations(rng, k, n, scale=None):
    """k rotations: Haar-like (QR of Gaussians) or, with ``scale``, Cayley transforms
    (I − K)⁻¹(I + K) of skew K of that size (small scale = small angles)."""
    G = rng.standard_normal((k, n, n))
    if scale is None:
        Q, Rr = np.linalg.qr(G)
        Q = Q * np.sign(np.diagonal(Rr, axis1=1, axis2=2))[:, None, :]
        Q[np.linalg.det(Q) < 0, :, 0] *= -1
        return Q
    K = sets.skew(G) * scale
    eye = np.eye(n)
    return np.linalg.solve(eye - K, eye + K)


def random_in_C(rng, k, n, gamma):
    """k matrices of C_γ: S + E with λ(S) ≥ γ (some exactly γ) and a large skew part E."""
    Q = random_rotations(rng, k, n)
    lam = gamma + rng.exponential(1.0, (k, n))
    lam[: k // 2, -1] = gamma  # on the boundary of C_γ
    S = np.einsum("kab,kb,kcb->kac", Q, lam, Q)
    E = rng.standard_normal((k, n, n)) * rng.exponential(3.0, (k, 1, 1))
    return S + sets.skew(E)


# ------------------------------------------------------------------------------- theorems
@pytest.mark.parametrize("n", [2, 3, 5])
@pytest.mark.parametrize("gamma", [0.0, 0.3, 1.0])
def test_theorem1_C_gamma_inside_I_gamma(n, gamma):
    rng = np.random.default_rng(n)
    A = random_in_C(rng, 10_000, n, gamma)
    assert sets.in_C(A, gamma).all()
    smin = np.linalg.svd(A, compute_uv=False)[:, -1]
    assert np.all(smin >= gamma - 1e-12 * np.maximum(1.0, np.abs(A).max(axis=(1, 2))))
    assert np.all(np.linalg.det(A) >= -1e-12)
    assert sets.in_I_lower(A, gamma, tol=1e-10).all()


def appendix_C(B, gamma):
    """The appendix's C ∈ C_γ for B ∉ C_γ: U Δ Uᵀ − E, δ_i = 1 + 2γ + |λ_i| (i < n), δ_n = γ."""
    S, E = sets.sym(B), sets.skew(B)
    lam, U = np.linalg.eigh(S)  # ascending: λ_n (the smallest) is column 0
    delta = 1.0 + 2.0 * gamma + np.abs(lam)
    delta[..., 0] = gamma
    return np.einsum("kab,kb,kcb->kac", U, delta, U) - E, lam


@pytest.mark.parametrize("n", [2, 3, 5])
@pytest.mark.parametrize("gamma", [0.0, 0.5])
def test_theorem2_appendix_construction(n, gamma):
    rng = np.random.default_rng(10 + n)
    k = 2000
    # half generic matrices, half B ∈ I_γ \ C_γ (rotated SPD matrices): the interesting case
    B1 = rng.standard_normal((k, n, n)) * 2
    Sp = random_in_C(rng, k, n, gamma + 0.1)
    Sp = sets.sym(Sp)
    B2 = random_rotations(rng, k, n) @ Sp
    B = np.concatenate([B1, B2])
    lmin = np.linalg.eigvalsh(sets.sym(B))[:, 0]
    B = B[lmin < gamma - 1e-3]
    assert len(B) > k // 2
    in_I = sets.in_I_lower(B, gamma, tol=0.0)
    assert in_I.sum() > k // 4  # many of the B are in I_γ yet not in C_γ
    assert not sets.in_C(B, gamma, tol=0.0).any()
    C, lam = appendix_C(B, gamma)
    assert sets.in_C(C, gamma, tol=1e-12).all()
    M = 0.5 * (B + C)
    assert not sets.in_I_lower(M, gamma, tol=1e-9).any()
    # (B + C)/2 is symmetric with the eigenvalue (λ_n + γ)/2 < γ, as in the proof
    assert np.allclose(M, sets.sym(M), atol=1e-12)
    np.testing.assert_allclose(np.linalg.eigvalsh(M)[:, 0], (lam[:, 0] + gamma) / 2, atol=1e-9)


@pytest.mark.parametrize("n", [2, 3, 5])
def test_lemma1_symmetry(n):
    rng = np.random.default_rng(20 + n)
    k, gamma = 3000, 0.4
    A = random_rotations(rng, k, n) @ sets.sym(random_in_C(rng, k, n, gamma))
    R, _ = polar(A)
    Q = random_rotations(rng, k, n, scale=rng.uniform(0.01, 1.5, (k, 1, 1)))
    RT = np.swapaxes(R, 1, 2)
    l_plus = np.linalg.eigvalsh(sets.sym(RT @ Q @ A))[:, 0]
    l_minus = np.linalg.eigvalsh(sets.sym(RT @ np.swapaxes(Q, 1, 2) @ A))[:, 0]
    # the proof's congruence by RᵀQᵀR makes the two spectra equal, not only the memberships
    np.testing.assert_allclose(l_plus, l_minus, atol=1e-9 * np.abs(A).max())
    member = sets.in_RC(Q @ A, R, gamma)
    assert 50 < member.sum() < k - 50  # both outcomes occur
    np.testing.assert_array_equal(member, sets.in_RC(np.swapaxes(Q, 1, 2) @ A, R, gamma))


# ----------------------------------------------------------------------------- membership
def test_membership_tolerances():
    A = np.diag([2.0, 1.0, 0.5])
    assert sets.in_upper(A, 2.0) and sets.in_upper(A, 2.0 - 1e-10)
    assert not sets.in_upper(A, 2.0 - 1e-6)
    assert sets.in_upper(A, 2.0 - 1e-6, tol=1e-6)
    assert sets.in_C(A, 0.5) and not sets.in_C(A, 0.5 + 1e-6) and sets.in_C(A, 0.5 + 1e-7, tol=1e-6)
    Rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])  # 90° about z
    assert not sets.in_C(Rz @ A, 0.1)  # sym part singular-ish: λmin = 0 < 0.1
    assert sets.in_RC(Rz @ A, Rz, 0.5)
    assert sets.in_I_lower(Rz @ A, 0.5)
    refl = np.diag([1.0, 1.0, -1.0])
    assert not sets.in_I_lower(refl, 0.5)
    batch = np.stack([A, 3 * A])
    np.testing.assert_array_equal(sets.in_upper(batch, np.array([2.0, 2.0])), [True, False])


def test_lmi_blocks_and_coefficients():
    rng = np.random.default_rng(3)
    for n in (2, 3, 4):
        A = rng.standard_normal((5, n, n))
        G = rng.uniform(0, 3, 5)
        R = random_rotations(rng, 5, n)
        z = np.concatenate([A.reshape(5, -1), G[:, None]], axis=1)
        np.testing.assert_allclose(np.einsum("abk,jk->jab", sets.upper_lmi_coefficients(n), z),
                                   sets.upper_lmi(A, G), atol=1e-14)
        np.testing.assert_allclose(np.einsum("jabk,jk->jab", sets.lower_lmi_coefficients(R), z),
                                   sets.lower_lmi(A, R, G), atol=1e-14)
        # PSD of the LMI blocks is exactly the membership
        psd_up = np.linalg.eigvalsh(sets.upper_lmi(A, G))[:, 0] >= 0
        np.testing.assert_array_equal(psd_up, np.linalg.norm(A, 2, axis=(1, 2)) <= G)


# ----------------------------------------------------------------------------- projections
def _solve(objective, cons):
    import warnings

    prob = cp.Problem(cp.Minimize(objective), cons)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # "may be inaccurate": see TIGHT
        prob.solve(solver="CLARABEL", **TIGHT)
    assert prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
    return prob


def _no_worse(value, prob):
    assert value <= prob.value + 1e-9 * max(1.0, abs(prob.value))


CASES = [(n, seed) for n in (2, 3, 5) for seed in range(3)]


@pytest.mark.parametrize("n,seed", CASES)
def test_project_upper_matches_sdp(n, seed):
    rng = np.random.default_rng(seed)
    A = rng.standard_normal((n, n)) * 2
    Gamma = 1.0 + seed * 0.5
    X = cp.Variable((n, n))
    prob = _solve(cp.sum_squares(X - A), [cp.bmat([[Gamma * np.eye(n), X], [X.T, Gamma * np.eye(n)]]) >> 0])
    np.testing.assert_allclose(sets.project_upper(A, Gamma), X.value, atol=1e-6)
    _no_worse(np.sum((sets.project_upper(A, Gamma) - A) ** 2), prob)
    assert sets.in_upper(sets.project_upper(A, Gamma), Gamma)


@pytest.mark.parametrize("n,seed", CASES)
def test_project_RC_matches_sdp(n, seed):
    rng = np.random.default_rng(100 + seed)
    A = rng.standard_normal((n, n)) * 2
    R = random_rotations(rng, 1, n)[0]
    gamma = 0.2 + 0.4 * seed
    X = cp.Variable((n, n))
    M = R.T @ X
    prob = _solve(cp.sum_squares(X - A), [0.5 * (M + M.T) - gamma * np.eye(n) >> 0])
    P = sets.project_RC(A, R, gamma)
    np.testing.assert_allclose(P, X.value, atol=1e-6)
    _no_worse(np.sum((P - A) ** 2), prob)
    assert sets.in_RC(P, R, gamma)
    np.testing.assert_allclose(sets.project_C(A, gamma), sets.project_RC(A, np.eye(n), gamma), atol=1e-12)


@pytest.mark.parametrize("n,seed", CASES)
@pytest.mark.parametrize("w", [0.3, 1.0, 4.0])
def test_project_upper_epigraph_matches_sdp(n, seed, w):
    rng = np.random.default_rng(200 + seed)
    A = rng.standard_normal((n, n)) * 2
    t0 = [0.5, -1.0, -20.0][seed]  # the last one projects to (0, 0)
    X, t = cp.Variable((n, n)), cp.Variable()
    prob = _solve(cp.sum_squares(X - A) + w * cp.square(t - t0),
                  [cp.bmat([[t * np.eye(n), X], [X.T, t * np.eye(n)]]) >> 0])
    P, tp = sets.project_upper_epigraph(A, t0, w)
    _no_worse(np.sum((P - A) ** 2) + w * (tp - t0) ** 2, prob)
    np.testing.assert_allclose(P, X.value, atol=1e-6)
    assert abs(tp - t.value) < 1e-6
    assert np.linalg.norm(P, 2) <= tp + 1e-12


@pytest.mark.parametrize("n,seed", CASES)
@pytest.mark.parametrize("w", [0.3, 1.0, 4.0])
def test_project_lower_epigraph_matches_sdp(n, seed, w):
    rng = np.random.default_rng(300 + seed)
    A = rng.standard_normal((n, n)) * 2
    R = random_rotations(rng, 1, n)[0]
    t0 = [0.5, 2.0, -3.0][seed]
    X, t = cp.Variable((n, n)), cp.Variable()
    M = R.T @ X
    prob = _solve(cp.sum_squares(X - A) + w * cp.square(t - t0), [0.5 * (M + M.T) - t * np.eye(n) >> 0])
    P, tp = sets.project_lower_epigraph(A, R, t0, w)
    _no_worse(np.sum((P - A) ** 2) + w * (tp - t0) ** 2, prob)
    np.testing.assert_allclose(P, X.value, atol=1e-6)
    assert abs(tp - t.value) < 1e-6
    assert sets.in_RC(P, R, tp)


def test_epigraph_projections_batched_and_ties():
    """Ties in the spectrum and batches: the scalar root is found (regression: with ties the
    old scan could return t unprojected)."""
    s = np.array([[1 / 3, -2 / 3, -2 / 3, -1 / 3], [2.0, 2.0, 2.0, 0.0]])
    t = np.array([-1.0, 0.0])
    s2, t2 = sets.clamp_above_epigraph(s, t, np.array([1.0, 1.0]))
    np.testing.assert_allclose(t2, [-1 / 3, 1.5])
    assert np.all(s2 <= t2[:, None] + 1e-15)
    # batched matrix projections equal the one-by-one results
    rng = np.random.default_rng(7)
    A = rng.standard_normal((6, 3, 3))
    R = random_rotations(rng, 6, 3)
    tt = rng.standard_normal(6)
    Pb, tb = sets.project_lower_epigraph(A, R, tt, 2.0)
    for j in range(6):
        Pj, tj = sets.project_lower_epigraph(A[j], R[j], tt[j], 2.0)
        np.testing.assert_allclose(Pb[j], Pj, atol=1e-13)
        np.testing.assert_allclose(tb[j], tj, atol=1e-13)
    Pu, tu = sets.project_upper_epigraph(A, tt, 2.0)
    assert np.all(np.linalg.norm(Pu, 2, axis=(1, 2)) <= tu + 1e-12)
