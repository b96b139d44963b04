"""Compiled kernels for 3×3 matrices (numba), shared by the core maths and the backends.

    eigh3              S = Q diag(λ) Qᵀ of a symmetric 3×3 S, λ ascending, Q orthogonal
    eigvalsh3          the λ of eigh3 alone
    gram_eigh3         eigh3 of MᵀM: σ² ascending and the right singular vectors of M
    eigh3_batch        eigh3 over S (k, 3, 3)
    closest_rotation3  R = argmin_{R ∈ SO(3)} ‖A − R‖_F for A (k, 3, 3), from gram_eigh3

The eigensolver is cyclic Jacobi, accurate to machine precision also for repeated eigenvalues
(near-identity Jacobians have them all the time), where the trigonometric closed form loses
digits. Kernels write into caller-provided scratch so that compiled loops over blocks do not
allocate.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

_JACOBI_SWEEPS = 12


@njit(cache=True, fastmath=False)
def _jacobi3(a, Q, vectors):
    """Cyclic Jacobi on the symmetric ``a (3, 3)`` in place, until its off-diagonal is
    negligible against its diagonal; with ``vectors``, the rotations are accumulated into the
    columns of ``Q`` (else ``Q`` is not touched)."""
    for _sweep in range(_JACOBI_SWEEPS):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        diag = a[0, 0] * a[0, 0] + a[1, 1] * a[1, 1] + a[2, 2] * a[2, 2]
        if off <= 1e-36 * diag or off == 0.0:
            break
        for p in range(2):
            for q in range(p + 1, 3):
                apq = a[p, q]
                if apq == 0.0:
                    continue
                theta = (a[q, q] - a[p, p]) / (2.0 * apq)
                t = 1.0 / (abs(theta) + np.sqrt(theta * theta + 1.0))
                if theta < 0.0:
                    t = -t
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(3):  # a ← a J (columns p, q)
                    akp = a[k, p]
                    akq = a[k, q]
                    a[k, p] = c * akp - s * akq
                    a[k, q] = s * akp + c * akq
                for k in range(3):  # a ← Jᵀ a (rows p, q)
                    apk = a[p, k]
                    aqk = a[q, k]
                    a[p, k] = c * apk - s * aqk
                    a[q, k] = s * apk + c * aqk
                a[p, q] = 0.0
                a[q, p] = 0.0
                if vectors:
                    for k in range(3):
                        qkp = Q[k, p]
                        qkq = Q[k, q]
                        Q[k, p] = c * qkp - s * qkq
                        Q[k, q] = s * qkp + c * qkq


@njit(cache=True, fastmath=False, inline="always")
def _fill3(s00, s01, s02, s11, s12, s22, a):
    a[0, 0] = s00; a[0, 1] = s01; a[0, 2] = s02
    a[1, 0] = s01; a[1, 1] = s11; a[1, 2] = s12
    a[2, 0] = s02; a[2, 1] = s12; a[2, 2] = s22


@njit(cache=True, fastmath=False)
def eigh3(s00, s01, s02, s11, s12, s22, lam, Q, a):
    """Eigen-decomposition of the symmetric matrix [[s00,s01,s02],[.,s11,s12],[.,.,s22]].

    Writes eigenvalues ascending into ``lam (3,)`` and eigenvectors as columns of ``Q (3, 3)``;
    ``a (3, 3)`` is scratch (no allocation inside the compiled loops).
    Cyclic Jacobi: each rotation zeroes one off-diagonal entry; converges quadratically, and
    the stopping test is relative to the diagonal so tiny off-diagonals of a nearly diagonal
    matrix are still removed.
    """
    _fill3(s00, s01, s02, s11, s12, s22, a)
    for i in range(3):
        for j in range(3):
            Q[i, j] = 1.0 if i == j else 0.0
    _jacobi3(a, Q, True)
    for i in range(3):
        lam[i] = a[i, i]
    # sort ascending (3 elements: insertion sort with column swaps)
    for i in range(1, 3):
        j = i
        while j > 0 and lam[j - 1] > lam[j]:
            tmp = lam[j]; lam[j] = lam[j - 1]; lam[j - 1] = tmp
            for k in range(3):
                tq = Q[k, j]; Q[k, j] = Q[k, j - 1]; Q[k, j - 1] = tq
            j -= 1


@njit(cache=True, fastmath=False)
def eigvalsh3(s00, s01, s02, s11, s12, s22, lam, a):
    """The eigenvalues alone of :func:`eigh3`, ascending in ``lam (3,)``: the same rotations,
    so the same values to the bit, without accumulating the vectors (a sixth less time in
    sv.measures' pass)."""
    _fill3(s00, s01, s02, s11, s12, s22, a)
    _jacobi3(a, a, False)
    l0, l1, l2 = a[0, 0], a[1, 1], a[2, 2]
    if l0 > l1:
        l0, l1 = l1, l0
    if l1 > l2:
        l1, l2 = l2, l1
    if l0 > l1:
        l0, l1 = l1, l0
    lam[0], lam[1], lam[2] = l0, l1, l2


@njit(cache=True, fastmath=False)
def gram_eigh3(M, lam, Q, a):
    """:func:`eigh3` of MᵀM for a 3×3 ``M``: σ² ascending in ``lam``, the right singular
    vectors as the columns of ``Q`` (``a`` is scratch for the upper triangle and eigh3)."""
    for r in range(3):   # MᵀM, upper triangle
        for c in range(r, 3):
            a[r, c] = M[0, r] * M[0, c] + M[1, r] * M[1, c] + M[2, r] * M[2, c]
    eigh3(a[0, 0], a[0, 1], a[0, 2], a[1, 1], a[1, 2], a[2, 2], lam, Q, a)



@njit(cache=True, parallel=True)
def eigh3_batch(S):
    """Batched :func:`eigh3` for ``S (k, 3, 3)`` symmetric: (λ (k, 3), Q (k, 3, 3))."""
    k = S.shape[0]
    lam = np.empty((k, 3))
    Q = np.empty((k, 3, 3))
    for i in prange(k):
        a = np.empty((3, 3))
        eigh3(S[i, 0, 0], S[i, 0, 1], S[i, 0, 2], S[i, 1, 1], S[i, 1, 2], S[i, 2, 2], lam[i], Q[i], a)
    return lam, Q


@njit(cache=True)
def closest_rotation3(A, R, ok):
    """R_t = u1v1ᵀ + u2v2ᵀ + (u1×u2)(v1×v2)ᵀ for each ``A (k, 3, 3)``: v1, v2 the eigenvectors
    of AᵀA for its two largest eigenvalues σ1² ≥ σ2², u_i = A v_i normalized (u2
    orthogonalized against u1). With both frames right-handed this is U D Vᵀ of :func:`bsi_icp.sv.polar.polar`,
    D = diag(1, 1, sign det UVᵀ), also for det A ≤ 0. It needs σ2 > 1e-6 σ1: ``ok[t]`` is
    False, and R_t unset, otherwise. When σ1 ≈ σ2 the two eigenvectors are ill-determined but
    their span is not, and R depends on the span only (its error stays at rounding level).
    Serial, as :mod:`bsi_icp.sv.measures`, beside the solver's OpenMP threads."""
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
