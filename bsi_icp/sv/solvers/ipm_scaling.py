"""Nesterov-Todd scaling of the interior point's blocks, and the longest step inside the cones.

For a primal block S ≻ 0 and its dual Y ≻ 0 (p×p), with Cholesky factors S = L_s L_sᵀ,
Y = L_y L_yᵀ and the SVD L_yᵀ L_s = U Λ Vᵀ, R = L_s V Λ^{-1/2} gives

    Rᵀ Y R = R⁻¹ S R⁻ᵀ = Λ,      W(u) = Rᵀ u R,      W_nt = R Rᵀ

(CVXOPT, §4.2 of "The CVXOPT linear and quadratic cone program solvers"). In the scaled space
both S and Y are diag(λ), and the step to the cone boundary is set by the least eigenvalue
of diag(λ)^{-1/2} D diag(λ)^{-1/2} for a direction D.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from . import ipm_kernels as kern


@dataclass(frozen=True)
class NTScaling:
    """The NT scaling of k blocks of size p: ``Rinv (k, p, p)`` = R⁻¹, ``lam (k, p)`` the
    scaled point λ, and ``G (k, p, p)`` = Rinvᵀ Rinv = W_nt⁻¹."""

    Rinv: np.ndarray
    lam: np.ndarray
    G: np.ndarray


@functools.lru_cache(maxsize=None)
def pairs(p: int) -> np.ndarray:
    """The Jacobi kernels' parallel ordering for p×p blocks (:func:`.ipm_kernels.round_robin`)."""
    return kern.round_robin(p)


def nt_scaling(S: np.ndarray, Y: np.ndarray) -> NTScaling:
    """Batched NT scaling of positive definite blocks ``S, Y (k, p, p)`` (compiled).

    Raises
    ------
    numpy.linalg.LinAlgError
        When a block of S or Y is not positive definite (it left the cone's interior).
    """
    Rinv, lam, G, ok = kern.nt_scaling(np.ascontiguousarray(S), np.ascontiguousarray(Y), pairs(S.shape[-1]))
    if not ok.all():
        raise np.linalg.LinAlgError("NT scaling: a block left the cone interior")
    return NTScaling(Rinv, lam, G)


def max_step(lam: np.ndarray, D: np.ndarray, alpha: float = 1.0) -> float:
    """Largest α' ≤ ``alpha`` with diag(lam_i) + α' D_i ⪰ 0 for every block (``lam (k, p)``,
    ``D (k, p, p)`` symmetric); never longer than the true step, at most 1e-4 shorter
    (relative)."""
    if D.shape[0] == 0:
        return alpha
    emin = kern.min_scaled_eig(lam, np.ascontiguousarray(D), alpha, pairs(D.shape[-1]))
    return alpha if emin >= -1.0 / alpha else -1.0 / emin
