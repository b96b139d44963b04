"""Batched polar decomposition: R ∈ SO(n) also for reflections and rank-deficient A."""

import numpy as np
import pytest

from bsi_icp.sv.polar import closest_rotation, polar


def check_polar(A, R, S, atol=1e-10):
    n = A.shape[-1]
    eye = np.eye(n)
    np.testing.assert_allclose(np.swapaxes(R, -1, -2) @ R, np.broadcast_to(eye, R.shape), atol=atol)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=atol)
    np.testing.assert_allclose(S, np.swapaxes(S, -1, -2), atol=atol)
    np.testing.assert_allclose(R @ S, A, atol=atol * max(1.0, np.abs(A).max()))


def frob_to_rotations(A, Q):
    return np.linalg.norm(A[:, None] - Q[None], axis=(-2, -1))


@pytest.mark.parametrize("n", [2, 3, 5])
def test_polar_generic_reflections_rank_deficient(n):
    rng = np.random.default_rng(n)
    k = 400
    A = rng.standard_normal((k, n, n))
    refl = np.eye(n)
    refl[0, 0] = -1
    head = A[: k // 4]
    head[np.linalg.det(head) > 0] = head[np.linalg.det(head) > 0] @ refl  # all det < 0
    U, s, Vt = np.linalg.svd(A[k // 4: k // 2])
    s[:, -1] = 0.0                                     # rank n−1
    A[k // 4: k // 2] = (U * s[:, None, :]) @ Vt
    U, s, Vt = np.linalg.svd(A[k // 2: 5 * k // 8])
    s[:, -2:] = 0.0                                    # rank n−2
    A[k // 2: 5 * k // 8] = (U * s[:, None, :]) @ Vt
    A[5 * k // 8] = 0.0
    assert (np.linalg.det(A[: k // 4]) < 0).all()
    R, S = polar(A)
    check_polar(A, R, S)
    pos = np.linalg.det(A) > 1e-9
    # for det A > 0, S is the PSD factor (the classical polar decomposition)
    assert (np.linalg.eigvalsh(S[pos])[:, 0] > -1e-10).all()
    # for det A < 0 exactly one eigenvalue of S is negative
    neg = np.linalg.det(A) < -1e-9
    assert ((np.linalg.eigvalsh(S[neg]) < 0).sum(axis=1) == 1).all()


@pytest.mark.parametrize("n", [2, 3])
def test_closest_rotation_beats_nearby_rotations(n):
    """R minimizes ‖A − Q‖_F over SO(n): compare with perturbed rotations Q = R expm(K)."""
    from scipy.linalg import expm

    rng = np.random.default_rng(10 + n)
    A = rng.standard_normal((50, n, n))
    R = closest_rotation(A)
    for _ in range(20):
        K = rng.standard_normal((n, n)) * 0.05
        Q = R @ expm(K - K.T)
        assert np.all(np.linalg.norm(A - Q, axis=(1, 2)) >= np.linalg.norm(A - R, axis=(1, 2)) - 1e-12)
    # and against many random rotations
    G = rng.standard_normal((2000, n, n))
    Qs, _ = np.linalg.qr(G)
    Qs[np.linalg.det(Qs) < 0, :, 0] *= -1
    best = frob_to_rotations(A, Qs).min(axis=1)
    assert np.all(np.linalg.norm(A - R, axis=(1, 2)) <= best + 1e-12)


def test_polar_shapes_and_rotations():
    rng = np.random.default_rng(0)
    A = rng.standard_normal((2, 3, 4, 4))
    R, S = polar(A)
    assert R.shape == S.shape == A.shape
    check_polar(A, R, S)
    R1, S1 = polar(A[1, 2])
    np.testing.assert_allclose(R1, R[1, 2], atol=1e-12)
    # a rotation is its own rotation factor, also the half-turn
    Q = np.diag([-1.0, -1.0, 1.0])
    np.testing.assert_allclose(closest_rotation(Q), Q, atol=1e-12)
    np.testing.assert_allclose(closest_rotation(3.0 * Q), Q, atol=1e-12)
    # a reflection gets det +1 and S = R^T A has one negative eigenvalue
    Rf, Sf = polar(np.diag([1.0, 2.0, -3.0]))
    assert np.isclose(np.linalg.det(Rf), 1.0)


def test_compiled_3x3_closest_rotation_is_the_svd_one_on_every_kind_of_block():
    """closest_rotation's compiled 3×3 path (AᵀA's eigenvectors and cross products) against
    polar's LAPACK SVD: generic, reflected, near-identity and equal-σ blocks, rank 2, and the
    rank ≤ 1 blocks it hands back to the SVD; leading batch axes are kept."""
    from bsi_icp.sv import linalg3

    rng = np.random.default_rng(7)

    def with_sigma(s_fn, k):
        U, s, Vt = np.linalg.svd(rng.standard_normal((k, 3, 3)))
        return (U * s_fn(s)[:, None, :]) @ Vt

    def rank(r):
        def f(s):
            s[:, r:] = 0.0
            return s
        return f

    def equal12(s):
        s[:, 1] = s[:, 0] * (1 + 1e-12)
        return s

    A = rng.standard_normal((300, 3, 3))
    A[:100][np.linalg.det(A[:100]) > 0] *= -1.0
    blocks = np.concatenate([A, np.eye(3) + 1e-9 * rng.standard_normal((50, 3, 3)), with_sigma(equal12, 50),
                             with_sigma(rank(2), 50), with_sigma(rank(1), 20), np.zeros((5, 3, 3))])
    R = closest_rotation(blocks.reshape(-1, 5, 3, 3))
    assert R.shape == (len(blocks) // 5, 5, 3, 3)
    R = R.reshape(-1, 3, 3)
    np.testing.assert_allclose(R, polar(blocks)[0], atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-13)
    # the compiled path declines exactly the blocks near rank 1, and solves the rest itself
    out, ok = np.empty_like(blocks), np.empty(len(blocks), dtype=bool)
    linalg3.closest_rotation3(np.ascontiguousarray(blocks), out, ok)
    assert ok[:-25].all() and not ok[-25:].any()
    np.testing.assert_allclose(out[ok], R[ok], atol=0.0)
