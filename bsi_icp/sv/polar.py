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

from .linalg3 import closest_rotation3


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
    (:func:`.linalg3.closest_rotation3`), with LAPACK's SVD for the blocks of rank ≤ 1 or near it."""
    A = np.asarray(A, dtype=float)
    if A.shape[-2:] != (3, 3) or A.size == 0:
        return polar(A)[0]
    flat = np.ascontiguousarray(A.reshape(-1, 3, 3))
    R = np.empty_like(flat)
    ok = np.empty(len(flat), dtype=np.bool_)
    closest_rotation3(flat, R, ok)
    if not ok.all():
        R[~ok] = polar(flat[~ok])[0]
    return R.reshape(A.shape)
