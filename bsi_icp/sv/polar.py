"""Batched polar decomposition A = R S with R ∈ SO(n) (paper §4.2, footnote 1).

For A = U Σ Vᵀ (SVD) let D = diag(1, …, 1, sign det(U Vᵀ)). Then

    R = U D Vᵀ ∈ SO(n),     S = V D Σ Vᵀ  (symmetric),     A = R S.

R is the rotation closest to A in Frobenius norm, also when det A < 0 (then S has one
negative eigenvalue) and when A is rank deficient (then any completion of the null space is a
minimizer; the one above is returned). Vectorized over a leading batch axis.

``closest_rotation`` of 3×3 blocks, called every Algorithm 2 round on every tet, is compiled
(numba): the same R from AᵀA's eigenvectors and cross products, 1.6 ms against 10.9 ms for
2 835 blocks, equal to the SVD's to 1e-13 (``tests/test_polar.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .solvers.kernels import eigh3


def polar(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Polar decompositions of ``A (..., n, n)``; returns ``R (..., n, n)`` in SO(n) and ``S``."""
    A = np.asarray(A, dtype=float)
    U, s, Vt = np.linalg.svd(A)
    det = np.linalg.det(U @ Vt)
    sign = np.where(det < 0, -1.0, 1.0)
    U = U.copy()
    U[..., :, -1] *= sign[..., None]
    s = s.copy()
    s[..., -1] *= sign
    R = U @ Vt
    S = np.einsum("...ki,...k,...kj->...ij", Vt, s, Vt)
    return R, S


def closest_rotation(A: np.ndarray) -> np.ndarray:
    """The rotation factor R of :func:`polar`, ``(..., n, n)``. For 3×3 blocks it is compiled
    (:func:`_closest3`), with LAPACK's SVD for the blocks of rank ≤ 1 or near it."""
    A = np.asarray(A, dtype=float)
    if A.shape[-2:] != (3, 3) or A.size == 0:
        return polar(A)[0]
    flat = np.ascontiguousarray(A.reshape(-1, 3, 3))
    R = np.empty_like(flat)
    ok = np.empty(len(flat), dtype=np.bool_)
    _closest3(flat, R, ok)
    if not ok.all():
        R[~ok] = polar(flat[~ok])[0]
    return R.reshape(A.shape)


@njit(cache=True)
def _closest3(A, R, ok):
    """R_t = u1v1ᵀ + u2v2ᵀ + (u1×u2)(v1×v2)ᵀ for each ``A (k, 3, 3)``: v1, v2 the eigenvectors
    of AᵀA for its two largest eigenvalues σ1² ≥ σ2², u_i = A v_i normalized (u2
    orthogonalized against u1). With both frames right-handed this is U D Vᵀ of :func:`polar`,
    D = diag(1, 1, sign det UVᵀ), also for det A ≤ 0. It needs σ2 > 1e-6 σ1: ``ok[t]`` is
    False, and R_t unset, otherwise. When σ1 ≈ σ2 the two eigenvectors are ill-determined but
    their span is not, and R depends on the span only (its error stays at rounding level).
    Serial, as :mod:`.measures`, beside the solver's OpenMP threads."""
    lam = np.empty(3)
    Q = np.empty((3, 3))
    a = np.empty((3, 3))
    g = np.empty((3, 3))
    u1 = np.empty(3)
    u2 = np.empty(3)
    for t in range(A.shape[0]):
        M = A[t]
        for r in range(3):   # AᵀA, upper triangle
            for c in range(r, 3):
                g[r, c] = M[0, r] * M[0, c] + M[1, r] * M[1, c] + M[2, r] * M[2, c]
        eigh3(g[0, 0], g[0, 1], g[0, 2], g[1, 1], g[1, 2], g[2, 2], lam, Q, a)
        s1 = np.sqrt(max(lam[2], 0.0))
        s2 = np.sqrt(max(lam[1], 0.0))
        if not s2 > 1e-6 * s1:
            ok[t] = False
            continue
        for r in range(3):
            u1[r] = M[r, 0] * Q[0, 2] + M[r, 1] * Q[1, 2] + M[r, 2] * Q[2, 2]
            u2[r] = M[r, 0] * Q[0, 1] + M[r, 1] * Q[1, 1] + M[r, 2] * Q[2, 1]
        n1 = np.sqrt(u1[0] * u1[0] + u1[1] * u1[1] + u1[2] * u1[2])
        for r in range(3):
            u1[r] /= n1
        d = u1[0] * u2[0] + u1[1] * u2[1] + u1[2] * u2[2]
        for r in range(3):
            u2[r] -= d * u1[r]
        n2 = np.sqrt(u2[0] * u2[0] + u2[1] * u2[1] + u2[2] * u2[2])
        for r in range(3):
            u2[r] /= n2
        u3x = u1[1] * u2[2] - u1[2] * u2[1]
        u3y = u1[2] * u2[0] - u1[0] * u2[2]
        u3z = u1[0] * u2[1] - u1[1] * u2[0]
        v3x = Q[1, 2] * Q[2, 1] - Q[2, 2] * Q[1, 1]
        v3y = Q[2, 2] * Q[0, 1] - Q[0, 2] * Q[2, 1]
        v3z = Q[0, 2] * Q[1, 1] - Q[1, 2] * Q[0, 1]
        for r in range(3):
            u3 = u3x if r == 0 else (u3y if r == 1 else u3z)
            for c in range(3):
                v3 = v3x if c == 0 else (v3y if c == 1 else v3z)
                R[t, r, c] = u1[r] * Q[c, 2] + u2[r] * Q[c, 1] + u3 * v3
        ok[t] = True
