"""Batched polar decomposition A = R S with R ∈ SO(n) (paper §4.2, footnote 1).

For A = U Σ Vᵀ (SVD) let D = diag(1, …, 1, sign det(U Vᵀ)). Then

    R = U D Vᵀ ∈ SO(n),     S = V D Σ Vᵀ  (symmetric),     A = R S.

R is the rotation closest to A in Frobenius norm, also when det A < 0 (then S has one
negative eigenvalue) and when A is rank deficient (then any completion of the null space is a
minimizer; the one above is returned). Vectorized over a leading batch axis.
"""

from __future__ import annotations

import numpy as np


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
    """The rotation factor R of :func:`polar`, ``(..., n, n)``."""
    return polar(A)[0]
