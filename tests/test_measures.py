"""The compiled block measurements match LAPACK's SVD, eigvalsh and det, also on the blocks
where a 3×3 eigensolver is least accurate (repeated singular values, near-singular blocks,
reflections)."""

import numpy as np

from bsi_icp.sv.measures import measure3
from bsi_icp.sv.polar import closest_rotation


def _blocks(rng, m):
    A = rng.standard_normal((m, 3, 3))
    Q = closest_rotation(rng.standard_normal((m, 3, 3)))
    A[: m // 6] = Q[: m // 6]                                   # rotations: σ = 1, 1, 1
    A[m // 6: m // 3] = 2.5 * Q[m // 6: m // 3]                 # scaled rotations
    A[m // 3: m // 2] = Q[m // 3: m // 2] @ np.diag([1.0, 1.0, 1e-7])   # nearly singular
    A[m // 2: 2 * m // 3] = Q[m // 2: 2 * m // 3] @ np.diag([1.0, 1.0, -1.0])   # reflections
    A[2 * m // 3: 2 * m // 3 + 5] = 0.0                          # zero blocks
    return A


def test_measures_match_lapack():
    rng = np.random.default_rng(0)
    m = 3000
    A = _blocks(rng, m)
    R = closest_rotation(A + 0.1 * rng.standard_normal((m, 3, 3)))
    up = rng.permutation(m)[: 2 * m // 3]
    lo = np.sort(rng.permutation(m)[: m // 2])
    out = measure3(A, R, up, lo)
    sv = np.linalg.svd(A, compute_uv=False)
    M = np.einsum("jca,jcb->jab", R[lo], A[lo])
    lmin = np.linalg.eigvalsh(0.5 * (M + M.transpose(0, 2, 1)))[:, 0]
    assert np.abs(out["smax"] - sv[up, 0]).max() < 1e-13
    # σmin from AᵀA: accurate to ε σmax² / σmin in absolute terms, and to ~1e-8 at σ = 1e-7
    assert np.abs(out["smin"] - sv[lo, -1]).max() < 1e-8
    big = sv[lo, -1] > 1e-3
    assert np.abs(out["smin"][big] - sv[lo, -1][big]).max() < 1e-13
    assert np.abs(out["lmin"] - lmin).max() < 1e-13
    assert np.abs(out["det"] - np.linalg.det(A[lo])).max() < 1e-13
    assert (out["det"][np.isin(lo, np.arange(m // 2, 2 * m // 3))] < 0).all()


def test_no_lower_blocks_needs_no_rotations():
    rng = np.random.default_rng(1)
    A = rng.standard_normal((10, 3, 3))
    out = measure3(A, None, np.arange(10), np.zeros(0, np.int64))
    assert set(out) == {"smax"}
    assert np.allclose(out["smax"], np.linalg.svd(A, compute_uv=False)[:, 0], atol=1e-13)


def test_extreme_singular_values_and_the_compiled_distortions_match_lapack():
    from bsi_icp import metrics
    from bsi_icp.sv.measures import extreme_singular_values

    rng = np.random.default_rng(2)
    A = _blocks(rng, 600)
    smax, smin = extreme_singular_values(A)
    sv = np.linalg.svd(A, compute_uv=False)
    assert np.abs(smax - sv[:, 0]).max() < 1e-13 and np.abs(smin - sv[:, -1]).max() < 1e-8
    fast, exact = metrics.tet_distortion(A, 1.3, compiled=True), metrics.tet_distortion(A, 1.3)
    assert np.array_equal(fast["flipped"], exact["flipped"]) and fast["flipped"].sum() > 0
    ok = sv[:, -1] > 1e-3   # away from the nearly singular blocks, where 1/σ3 amplifies the error
    for k in ("isometric", "scaled_isometric", "conformal"):
        assert np.allclose(fast[k][ok], exact[k][ok], rtol=1e-12, atol=0)


def test_eigenvalues_alone_are_the_decomposition_s_to_the_bit():
    """linalg3.eigvalsh3 takes eigh3's rotations without the vectors: the same λ, ascending,
    also for repeated and nearly repeated eigenvalues (near-rotation Gram matrices)."""
    from scipy.spatial.transform import Rotation

    from bsi_icp.sv.linalg3 import eigh3, eigvalsh3

    rng = np.random.default_rng(7)
    R = Rotation.random(200, random_state=8).as_matrix()
    S = np.concatenate([R @ np.diag([1.0, 1.0, 2.0]) @ R.transpose(0, 2, 1),                  # repeated
                        R @ np.diag([1.0, 1.0 + 1e-9, 1.0 + 2e-9]) @ R.transpose(0, 2, 1),    # nearly all three
                        (lambda A: A + A.transpose(0, 2, 1))(rng.standard_normal((200, 3, 3))),  # indefinite
                        np.repeat(np.eye(3)[None], 3, axis=0)])
    lam, lam2, Q, a = np.empty(3), np.empty(3), np.empty((3, 3)), np.empty((3, 3))
    for s in S:
        args = (s[0, 0], s[0, 1], s[0, 2], s[1, 1], s[1, 2], s[2, 2])
        eigh3(*args, lam, Q, a)
        eigvalsh3(*args, lam2, a)
        np.testing.assert_array_equal(lam2, lam)
        np.testing.assert_allclose(lam2, np.linalg.eigvalsh(s), rtol=0, atol=1e-13 * max(1.0, np.abs(s).max()))
