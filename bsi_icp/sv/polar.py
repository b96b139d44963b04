"""Batched polar decomposition A = R S with R ∈ SO(n) (paper §4.2, footnote 1).

For A = U Σ Vᵀ (SVD) let D = diag(1, …, 1, sign det(U Vᵀ)). Then

    R = U D Vᵀ ∈ SO(n),     S = V D Σ Vᵀ  (symmetric),     A = R S.

R is the rotation closest to A in Frobenius norm, also when det A < 0 (then S has one
negative eigenvalue) and when A is rank deficient (then any completion of the null space is a
minimizer; the one above is returned). Vectorized over a leading batch axis.

``closest_rotation`` of 3×3 blocks, called every Algorithm 2 round on every tet, is compiled
(numba): the same R from AᵀA's eigenvectors and cross products, several times faster than the
batched SVD and equal to it to 1e-13 (``tests/test_polar.py``).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .solvers.kernels import gram_eigh3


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
    U = np.empty((3, 3))   # columns u1, u2, u1×u2
    V = np.empty((3, 3))   # columns v1, v2, v1×v2
    for t in range(A.shape[0]):
        M = A[t]
        gram_eigh3(M, lam, Q, a)
        if not np.sqrt(max(lam[1], 0.0)) > 1e-6 * np.sqrt(max(lam[2], 0.0)):
            ok[t] = False
            continue
        for r in range(3):
            V[r, 0], V[r, 1] = Q[r, 2], Q[r, 1]
        for j in range(2):
            for r in range(3):
                U[r, j] = M[r, 0] * V[0, j] + M[r, 1] * V[1, j] + M[r, 2] * V[2, j]
        d = U[0, 0] * U[0, 1] + U[1, 0] * U[1, 1] + U[2, 0] * U[2, 1]
        n1 = U[0, 0] * U[0, 0] + U[1, 0] * U[1, 0] + U[2, 0] * U[2, 0]
        for r in range(3):   # u2 orthogonalized against u1, then both normalized
            U[r, 1] -= d / n1 * U[r, 0]
        for j in range(2):
            n = np.sqrt(U[0, j] * U[0, j] + U[1, j] * U[1, j] + U[2, j] * U[2, j])
            for r in range(3):
                U[r, j] /= n
        for F in (U, V):     # third columns: the cross products, so both frames are right-handed
            F[0, 2] = F[1, 0] * F[2, 1] - F[2, 0] * F[1, 1]
            F[1, 2] = F[2, 0] * F[0, 1] - F[0, 0] * F[2, 1]
            F[2, 2] = F[0, 0] * F[1, 1] - F[1, 0] * F[0, 1]
        for r in range(3):
            for c in range(3):
                R[t, r, c] = U[r, 0] * V[c, 0] + U[r, 1] * V[c, 1] + U[r, 2] * V[c, 2]
        ok[t] = True
