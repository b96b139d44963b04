"""The convex sets of paper §4 for n×n matrices, any n, vectorized over a batch axis.

    C^Γ   = {A : [[Γ I, A], [Aᵀ, Γ I]] ⪰ 0}  = {A : σmax(A) ≤ Γ}                  (eq. 5)
    C_γ   = {A : (A + Aᵀ)/2 ⪰ γ I}                                              (eq. 7)
    R C_γ = {R X : X ∈ C_γ} = {A : sym(Rᵀ A) ⪰ γ I}

C_γ ⊂ I_γ = {σmin ≥ γ, det ≥ 0} (Theorem 1) and is a maximal convex subset of it (Theorem 2).

Projections are Euclidean (Frobenius) and closed form:
  * onto C^Γ: clamp the singular values at Γ;
  * onto R C_γ: write RᵀA = S + K (symmetric + antisymmetric), clamp the eigenvalues of S from
    below at γ, keep K, rotate back;
  * onto the epigraphs {(A, t): σmax(A) ≤ t} and {(A, t): λmin(sym RᵀA) ≥ t}, with weight ω
    on t (distance² = ‖A'−A‖²_F + ω (t'−t)²): the clamped values and t' meet at the root of a
    monotone scalar equation, found exactly by scanning the sorted spectrum.
Shapes: ``A (..., n, n)``, bounds ``(...)`` broadcasting against the batch axes.
"""

from __future__ import annotations

import numpy as np

# ------------------------------------------------------------------------------------------
# Membership
# ------------------------------------------------------------------------------------------


def sym(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A + np.swapaxes(A, -1, -2))


def skew(A: np.ndarray) -> np.ndarray:
    return 0.5 * (A - np.swapaxes(A, -1, -2))


def _rel_tol(bound, tol):
    return tol * np.maximum(np.abs(bound), 1.0)


def in_upper(A: np.ndarray, Gamma, tol: float = 1e-9) -> np.ndarray:
    """A ∈ C^Γ, i.e. σmax(A) ≤ Γ (1 + tol) for |Γ| ≥ 1, Γ + tol otherwise. Returns bool (...)."""
    return np.linalg.norm(A, ord=2, axis=(-2, -1)) <= Gamma + _rel_tol(Gamma, tol)


def in_C(A: np.ndarray, gamma, tol: float = 1e-9) -> np.ndarray:
    """A ∈ C_γ, i.e. λmin((A + Aᵀ)/2) ≥ γ within tol. Returns bool (...)."""
    lmin = np.linalg.eigvalsh(sym(A))[..., 0]
    return lmin >= gamma - _rel_tol(gamma, tol)


def in_RC(A: np.ndarray, R: np.ndarray, gamma, tol: float = 1e-9) -> np.ndarray:
    """A ∈ R C_γ, i.e. λmin(sym(RᵀA)) ≥ γ within tol."""
    return in_C(np.swapaxes(R, -1, -2) @ A, gamma, tol)


def in_I_lower(A: np.ndarray, gamma, tol: float = 1e-9) -> np.ndarray:
    """A ∈ I_γ = {σmin(A) ≥ γ, det A ≥ 0} (eq. 4), the non-convex set C_γ approximates."""
    smin = np.linalg.svd(A, compute_uv=False)[..., -1]
    return (smin >= gamma - _rel_tol(gamma, tol)) & (np.linalg.det(A) >= -tol)


# ------------------------------------------------------------------------------------------
# LMI coefficient blocks (used by the SDP backends)
# ------------------------------------------------------------------------------------------


def upper_lmi(A: np.ndarray, Gamma) -> np.ndarray:
    """The matrix [[Γ I, A], [Aᵀ, Γ I]] of eq. (5), ``(..., 2n, 2n)``; PSD iff σmax(A) ≤ Γ."""
    A = np.asarray(A, dtype=float)
    n = A.shape[-1]
    G = np.asarray(Gamma, dtype=float)[..., None, None] * np.eye(n)
    top = np.concatenate([np.broadcast_to(G, A.shape), A], axis=-1)
    bot = np.concatenate([np.swapaxes(A, -1, -2), np.broadcast_to(G, A.shape)], axis=-1)
    return np.concatenate([top, bot], axis=-2)


def lower_lmi(A: np.ndarray, R: np.ndarray, gamma) -> np.ndarray:
    """The matrix sym(RᵀA) − γ I, ``(..., n, n)``; PSD iff A ∈ R C_γ."""
    n = A.shape[-1]
    return sym(np.swapaxes(R, -1, -2) @ A) - np.asarray(gamma, dtype=float)[..., None, None] * np.eye(n)


def upper_lmi_coefficients(n: int) -> np.ndarray:
    """Tensor ``C (2n, 2n, n²+1)`` with ``upper_lmi(A, Γ) = C @ [vec(A); Γ]`` (row-major vec)."""
    C = np.zeros((2 * n, 2 * n, n * n + 1))
    for a in range(n):
        C[a, a, n * n] = 1.0
        C[n + a, n + a, n * n] = 1.0
        for b in range(n):
            C[a, n + b, a * n + b] = 1.0
            C[n + b, a, a * n + b] = 1.0
    return C


def lower_lmi_coefficients(R: np.ndarray) -> np.ndarray:
    """Tensor ``C (..., n, n, n²+1)`` with ``lower_lmi(A, R, γ) = C @ [vec(A); γ]``.

    Entry (a, b) of sym(RᵀA) is ½ Σ_c (R_ca A_cb + R_cb A_ca): coefficient ½R_ca on A_cb and
    ½R_cb on A_ca; the bound enters with −δ_ab.
    """
    R = np.asarray(R, dtype=float)
    n = R.shape[-1]
    batch = R.shape[:-2]
    C = np.zeros(batch + (n, n, n, n))  # (a, b, c, e): coefficient of A_ce in entry (a, b)
    eye = np.eye(n)
    Rt = 0.5 * np.swapaxes(R, -1, -2)   # Rt[..., a, c] = ½ R_ca
    for j in range(n):                  # n strided additions: faster than the equivalent einsum
        C[..., :, j, :, j] += Rt        # ½ R_ca δ_eb: entry (a, b = j), coefficient of A_cj
        C[..., j, :, :, j] += Rt        # ½ R_cb δ_ea: entry (a = j, b), coefficient of A_cj
    C = C.reshape(batch + (n, n, n * n))
    g = np.broadcast_to(-eye, batch + (n, n))[..., None]
    return np.concatenate([C, g], axis=-1)


# ------------------------------------------------------------------------------------------
# Projections
# ------------------------------------------------------------------------------------------


def project_upper(A: np.ndarray, Gamma) -> np.ndarray:
    """Euclidean projection of A onto C^Γ: U min(Σ, Γ) Vᵀ."""
    U, s, Vt = np.linalg.svd(np.asarray(A, dtype=float))
    s = np.minimum(s, np.asarray(Gamma, dtype=float)[..., None])
    return (U * s[..., None, :]) @ Vt


def project_RC(A: np.ndarray, R: np.ndarray, gamma) -> np.ndarray:
    """Euclidean projection of A onto R C_γ: R (Q max(Λ, γ) Qᵀ + K) for RᵀA = QΛQᵀ + K."""
    M = np.swapaxes(R, -1, -2) @ np.asarray(A, dtype=float)
    lam, Q = np.linalg.eigh(sym(M))
    lam = np.maximum(lam, np.asarray(gamma, dtype=float)[..., None])
    return R @ ((Q * lam[..., None, :]) @ np.swapaxes(Q, -1, -2) + skew(M))


def project_C(A: np.ndarray, gamma) -> np.ndarray:
    """Euclidean projection onto C_γ (R = I)."""
    n = A.shape[-1]
    return project_RC(A, np.broadcast_to(np.eye(n), np.shape(A)), gamma)


def clamp_above_epigraph(s: np.ndarray, t: np.ndarray, w=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Project (s, t) onto {(s', t'): s'_i ≤ t'} under ‖s'−s‖² + w (t'−t)², w > 0.

    ``s (..., n)``, ``t (...)``. Returns (s', t') with s' = min(s, t'). t' is the root of the
    increasing h(τ) = w (τ − t) − Σ_i (s_i − τ)_+. For k = 0..n let
    τ_k = (w t + Σ_{i≤k} s_(i)) / (w + k) (s sorted descending), the root of the linear piece
    that clamps the k largest entries; since Σ_{i≤k}(s_(i) − τ) ≤ Σ_i (s_i − τ)_+, every τ_k is
    ≤ the root and the right k attains it, so t' = max_k τ_k. This needs no tie handling, so
    ties and rounding cannot leave (s, t) unprojected.
    """
    s = np.asarray(s, dtype=float)
    t = np.asarray(t, dtype=float)
    w = np.broadcast_to(np.asarray(w, dtype=float), t.shape)
    n = s.shape[-1]
    order = np.sort(s, axis=-1)[..., ::-1]  # descending
    csum = np.concatenate([np.zeros(t.shape + (1,)), np.cumsum(order, axis=-1)], axis=-1)
    cand = (w[..., None] * t[..., None] + csum) / (w[..., None] + np.arange(n + 1))
    tp = np.max(cand, axis=-1)
    return np.minimum(s, tp[..., None]), tp


def project_upper_epigraph(A: np.ndarray, t, w=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Project (A, t) onto {(A', t'): σmax(A') ≤ t'} under ‖A'−A‖²_F + w (t'−t)².

    Singular values are non-negative, so when w t + Σσ ≤ 0 the answer is (0, 0).
    """
    A = np.asarray(A, dtype=float)
    U, s, Vt = np.linalg.svd(A)
    t = np.asarray(t, dtype=float) * np.ones(A.shape[:-2])
    s2, t2 = clamp_above_epigraph(s, t, w)
    zero = t2 <= 0
    s2 = np.where(zero[..., None], 0.0, np.maximum(s2, 0.0))
    t2 = np.where(zero, 0.0, t2)
    return (U * s2[..., None, :]) @ Vt, t2


def project_lower_epigraph(A: np.ndarray, R: np.ndarray, t, w=1.0) -> tuple[np.ndarray, np.ndarray]:
    """Project (A, t) onto {(A', t'): λmin(sym RᵀA') ≥ t'} under ‖A'−A‖²_F + w (t'−t)²."""
    A = np.asarray(A, dtype=float)
    M = np.swapaxes(R, -1, -2) @ A
    lam, Q = np.linalg.eigh(sym(M))
    t = np.asarray(t, dtype=float) * np.ones(A.shape[:-2])
    neg, tn = clamp_above_epigraph(-lam, -t, w)  # λ' ≥ t'  ⇔  −λ' ≤ −t'
    lam2, t2 = -neg, -tn
    return R @ ((Q * lam2[..., None, :]) @ np.swapaxes(Q, -1, -2) + skew(M)), t2
