"""What the bounds of a StepProblem are checked against, for 3×3 blocks, compiled (numba).

For each block A_j (3×3):

    σmax(A_j), σmin(A_j)     from the eigenvalues of AᵀA (σ² ascending, cyclic Jacobi),
    λmin(sym R_jᵀA_j)        the least eigenvalue of ½(RᵀA + AᵀR),
    det A_j                  by cofactors.

σ from AᵀA is accurate to about ε σmax²/σmin absolutely, 1e-15 for the σmax/σmin ≤ 100 of any
bounded map, far below the certificate's 1e-9. One compiled pass replaces a batched LAPACK SVD,
an eigvalsh and a det, which matters because the active set, the re-fit and every certificate
measure several times per round.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from .linalg3 import eigvalsh3


@njit(cache=True)
def _measure(A, R, both, lo, svmax, svmin, lmin, det):
    # serial on purpose: a parallel version competes with the solver's OpenMP threads and made
    # whole registrations slower (docs/solver.md, "Designs measured and not used")
    lam = np.empty(3)
    a = np.empty((3, 3))
    g = np.empty((3, 3))
    for t in range(len(both)):      # σ² = eig(AᵀA), once per block with any bound
        M = A[both[t]]
        for r in range(3):   # AᵀA, upper triangle
            for c in range(r, 3):
                g[r, c] = M[0, r] * M[0, c] + M[1, r] * M[1, c] + M[2, r] * M[2, c]
        eigvalsh3(g[0, 0], g[0, 1], g[0, 2], g[1, 1], g[1, 2], g[2, 2], lam, a)
        svmax[t] = np.sqrt(max(lam[2], 0.0))
        svmin[t] = np.sqrt(max(lam[0], 0.0))
    for i in range(len(lo)):        # λmin(sym RᵀA) and det on the lower blocks
        j = lo[i]
        M = A[j]
        Rj = R[j]
        for r in range(3):   # sym(RᵀA), upper triangle
            for c in range(r, 3):
                v = 0.0
                for k in range(3):
                    v += Rj[k, r] * M[k, c] + Rj[k, c] * M[k, r]
                g[r, c] = 0.5 * v
        eigvalsh3(g[0, 0], g[0, 1], g[0, 2], g[1, 1], g[1, 2], g[2, 2], lam, a)
        lmin[i] = lam[0]
        det[i] = (M[0, 0] * (M[1, 1] * M[2, 2] - M[1, 2] * M[2, 1])
                  - M[0, 1] * (M[1, 0] * M[2, 2] - M[1, 2] * M[2, 0])
                  + M[0, 2] * (M[1, 0] * M[2, 1] - M[1, 1] * M[2, 0]))


def measure3(A: np.ndarray, R: np.ndarray | None, up: np.ndarray, lo: np.ndarray) -> dict:
    """``A (m, 3, 3)``, ``R (m, 3, 3)`` (needed when ``lo`` is not empty), block indices ``up``
    and ``lo``. Returns ``smax (len up)`` and ``lmin``, ``smin``, ``det (len lo)``."""
    A = np.ascontiguousarray(A, dtype=float)
    up = np.asarray(up, dtype=np.int64)
    lo = np.ascontiguousarray(lo, dtype=np.int64)
    both, inv = np.unique(np.concatenate([up, lo]), return_inverse=True)
    Rc = np.ascontiguousarray(R, dtype=float) if len(lo) else np.zeros((1, 3, 3))
    svmax, svmin = np.empty(len(both)), np.empty(len(both))
    lmin, det = np.empty(len(lo)), np.empty(len(lo))
    _measure(A, Rc, both, lo, svmax, svmin, lmin, det)
    out = {"smax": svmax[inv[:len(up)]]}
    if len(lo):
        out.update(lmin=lmin, smin=svmin[inv[len(up):]], det=det)
    return out


def extreme_singular_values(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The largest and smallest singular values of every block of ``A (m, d, d')``, each
    ``(m,)``: for 3×3 blocks from the eigenvalues of AᵀA (the compiled pass above; three to four
    times faster than LAPACK's batched SVD), for others by the SVD."""
    A = np.ascontiguousarray(A, dtype=float)
    if A.shape[1:] != (3, 3):
        sig = np.linalg.svd(A, compute_uv=False)
        return sig[:, 0], sig[:, -1]
    smax, smin = np.empty(len(A)), np.empty(len(A))
    _measure(A, np.zeros((1, 3, 3)), np.arange(len(A), dtype=np.int64), np.zeros(0, np.int64), smax, smin,
             np.empty(0), np.empty(0))
    return smax, smin
