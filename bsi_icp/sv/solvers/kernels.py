"""Compiled per-block kernels of the ADMM backend (numba, parallel over blocks).

Blocks are 3×3 matrices stored row-major in rows of length 9. Everything here is closed form
plus the 3×3 eigensolver of :mod:`bsi_icp.sv.linalg3`.

    clamp_top             the scalar root of the weighted epigraph projection (sets.clamp_above_epigraph)
    upper_update          z ← Π_{σmax(A) ≤ t}(v + u), u ← u + v − z  (ADMM local step, C^Γ copies)
    lower_update          z ← Π_{λmin(sym RᵀA) ≥ t}(v + u), u ← u + v − z  (R·C_γ copies)
    project_*_batch       the projections alone, batched (tests, benchmarks)
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

from ..linalg3 import eigh3

_CHUNK = 512  # blocks per parallel task: scratch is allocated once per chunk


@njit(cache=True, fastmath=False)
def clamp_top(s_desc, t, w):
    """t' of the projection of (s, t) onto {s'_i ≤ t'} under ‖s'−s‖² + w (t'−t)².

    ``s_desc (3,)`` sorted descending. Returns (t', k) with k the number of clamped entries
    (k = 0: already inside, t' = t).
    """
    if t >= s_desc[0]:
        return t, 0
    acc = w * t
    for k in range(1, 4):
        acc += s_desc[k - 1]
        cand = acc / (w + k)
        nxt = s_desc[k] if k < 3 else -np.inf
        if s_desc[k - 1] > cand and cand >= nxt:
            return cand, k
    return acc / (w + 3.0), 3  # not reached for finite input


@njit(cache=True, fastmath=False)
def _project_upper(p, t, w, out, lam, Q, sd, m3):
    """Project (A = p[0:9], t) onto {σmax(A) ≤ t}; writes A' into out[0:9], returns t'."""
    fro = 0.0
    for i in range(9):
        fro += p[i] * p[i]
    if t >= 0.0 and fro <= t * t:  # ‖A‖_F ≤ t ⇒ σmax ≤ t
        for i in range(9):
            out[i] = p[i]
        return t
    # AᵀA = V diag(σ²) Vᵀ
    g00 = p[0] * p[0] + p[3] * p[3] + p[6] * p[6]
    g01 = p[0] * p[1] + p[3] * p[4] + p[6] * p[7]
    g02 = p[0] * p[2] + p[3] * p[5] + p[6] * p[8]
    g11 = p[1] * p[1] + p[4] * p[4] + p[7] * p[7]
    g12 = p[1] * p[2] + p[4] * p[5] + p[7] * p[8]
    g22 = p[2] * p[2] + p[5] * p[5] + p[8] * p[8]
    eigh3(g00, g01, g02, g11, g12, g22, lam, Q, m3)
    for i in range(3):  # descending singular values; column 2 − i of Q is its vector
        sd[i] = np.sqrt(max(lam[2 - i], 0.0))
    tp, k = clamp_top(sd, t, w)
    if k == 0:
        for i in range(9):
            out[i] = p[i]
        return t
    if tp <= 0.0:
        for i in range(9):
            out[i] = 0.0
        return 0.0
    # A' = A (I − Σ_clamped (1 − t'/σ_i) v_i v_iᵀ): only the clamped (largest, hence
    # well-separated from 0) singular directions are touched, so no division by small σ.
    for r in range(3):
        for c in range(3):
            out[3 * r + c] = p[3 * r + c]
    for i in range(k):
        ci = 1.0 - tp / sd[i]
        col = 2 - i
        v0 = Q[0, col]; v1 = Q[1, col]; v2 = Q[2, col]
        for r in range(3):
            av = p[3 * r] * v0 + p[3 * r + 1] * v1 + p[3 * r + 2] * v2
            out[3 * r] -= ci * av * v0
            out[3 * r + 1] -= ci * av * v1
            out[3 * r + 2] -= ci * av * v2
    return tp


@njit(cache=True, fastmath=False)
def _project_lower(p, R, t, w, out, lam, Q, sd, m3):
    """Project (A = p[0:9], t) onto {λmin(sym RᵀA) ≥ t}; writes A' into out, returns t'."""
    # M = RᵀA, S = sym(M)
    for a in range(3):
        for b in range(3):
            m3[a, b] = R[a] * p[b] + R[3 + a] * p[3 + b] + R[6 + a] * p[6 + b]
    s00 = m3[0, 0] - t
    s01 = 0.5 * (m3[0, 1] + m3[1, 0])
    s02 = 0.5 * (m3[0, 2] + m3[2, 0])
    s11 = m3[1, 1] - t
    s12 = 0.5 * (m3[1, 2] + m3[2, 1])
    s22 = m3[2, 2] - t
    # Cholesky of S − tI: success (strictly positive pivots) ⇒ inside
    d0 = s00
    if d0 > 0.0:
        l10 = s01 / d0
        l20 = s02 / d0
        d1 = s11 - l10 * s01
        if d1 > 0.0:
            l21 = (s12 - l20 * s01) / d1
            d2 = s22 - l20 * s02 - l21 * l21 * d1
            if d2 > 0.0:
                for i in range(9):
                    out[i] = p[i]
                return t
    eigh3(s00 + t, s01, s02, s11 + t, s12, s22 + t, lam, Q, m3)
    for i in range(3):  # −λ descending
        sd[i] = -lam[i]
    ntp, k = clamp_top(sd, -t, w)
    tp = -ntp
    for i in range(9):
        out[i] = p[i]
    if k == 0:
        return t
    # A' = A + R Σ_clamped (t' − λ_i) q_i q_iᵀ
    for i in range(k):
        di = tp - lam[i]
        q0 = Q[0, i]; q1 = Q[1, i]; q2 = Q[2, i]
        for r in range(3):
            rq = R[3 * r] * q0 + R[3 * r + 1] * q1 + R[3 * r + 2] * q2
            out[3 * r] += di * rq * q0
            out[3 * r + 1] += di * rq * q1
            out[3 * r + 2] += di * rq * q2
    return tp


@njit(cache=True, parallel=True, fastmath=False)
def _copy_update(a, b, idx, R, lower, z, u, alpha, w, wblk, acc):
    """ADMM local step for the C^Γ copies (``lower`` False) or the R·C_γ copies (True, ``R (m, 9)``
    row-major rotations); also accumulates the Jᵀ right-hand side.

    ``a (9m,)`` = J x + j0 at the new x̃, ``b (k,)`` the bound values G x̃ + g0 on blocks
    ``idx (k,)``; ``z, u (k, 10)`` copies and scaled duals ([vec A, t] rows), updated in place
    with relaxation ``alpha`` and scalar weight ``w``. ``acc (9m,)`` gets
    ``wblk_j (z − u)[0:9]`` added at block idx_j (the J part of MᵀW(z − u)); the scalar part
    is returned in z/u for the caller.
    """
    k = len(idx)
    nchunk = (k + _CHUNK - 1) // _CHUNK
    for c in prange(nchunk):
        p = np.empty(10)
        out = np.empty(9)
        lam = np.empty(3)
        Q = np.empty((3, 3))
        sd = np.empty(3)
        m3 = np.empty((3, 3))
        for i in range(c * _CHUNK, min(k, (c + 1) * _CHUNK)):
            j = idx[i]
            for r in range(9):
                v = alpha * a[9 * j + r] + (1.0 - alpha) * z[i, r]
                p[r] = v + u[i, r]
                u[i, r] += v  # u ← u + v − z_new, finished below
            vt = alpha * b[i] + (1.0 - alpha) * z[i, 9]
            if lower:
                tp = _project_lower(p, R[j], vt + u[i, 9], w, out, lam, Q, sd, m3)
            else:
                tp = _project_upper(p, vt + u[i, 9], w, out, lam, Q, sd, m3)
            u[i, 9] += vt - tp
            z[i, 9] = tp
            for r in range(9):
                z[i, r] = out[r]
                u[i, r] -= out[r]
                acc[9 * j + r] += wblk[i] * (out[r] - u[i, r])


_NO_R = np.zeros((1, 9))


def upper_update(a, b, idx, z, u, alpha, w, wblk, acc):
    """:func:`_copy_update` for the C^Γ copies."""
    _copy_update(a, b, idx, _NO_R, False, z, u, alpha, w, wblk, acc)


def lower_update(a, b, idx, R, z, u, alpha, w, wblk, acc):
    """:func:`_copy_update` for the R·C_γ copies; ``R (m, 9)`` row-major rotations."""
    _copy_update(a, b, idx, R, True, z, u, alpha, w, wblk, acc)


@njit(cache=True, parallel=True)
def _project_batch(A, R, t, w, lower):
    """Π onto {λmin(sym R_iᵀA_i) ≥ t_i} (``lower``) or {σmax(A_i) ≤ t_i} for ``A (k, 9)``,
    ``R (k, 9)`` (unused for the upper set), ``t (k,)``; returns (A', t')."""
    k = A.shape[0]
    outA = np.empty_like(A)
    outt = np.empty(k)
    for i in prange(k):
        lam = np.empty(3)
        Q = np.empty((3, 3))
        sd = np.empty(3)
        m3 = np.empty((3, 3))
        if lower:
            outt[i] = _project_lower(A[i], R[i], t[i], w, outA[i], lam, Q, sd, m3)
        else:
            outt[i] = _project_upper(A[i], t[i], w, outA[i], lam, Q, sd, m3)
    return outA, outt


def project_upper_batch(A, t, w):
    """Π onto {σmax(A) ≤ t} for ``A (k, 9)``, ``t (k,)``; returns (A', t') (used by tests)."""
    return _project_batch(A, np.zeros((1, 9)), t, w, False)


def project_lower_batch(A, R, t, w):
    """Π onto {λmin(sym RᵀA) ≥ t} for ``A, R (k, 9)``, ``t (k,)``; returns (A', t')."""
    return _project_batch(A, R, t, w, True)
