"""The LMI blocks of a StepProblem as the interior point sees them: M_i(d) = Σ_a C_ia z_ia(d).

A block's matrix is linear in its coordinates z_i = Z_i d + z0_i = [vec A_i; bound_i]
(d = x − x_ref), with the coefficient tensors C_ia of :mod:`bsi_icp.sv.sets`
(``upper_lmi_coefficients``: the 6×6 [[Γ I, A], [Aᵀ, Γ I]] ⪰ 0; ``lower_lmi_coefficients``:
the 3×3 sym(R_iᵀA_i) − γ_i I ⪰ 0). A group holds the blocks of one kind and evaluates, for all
blocks at once by compiled kernels (:mod:`.ipm_kernels`), the matrices M_i(d), the adjoint
Σ_i Z_iᵀ [tr(C_a U_i)]_a and the blocks' local Schur complements.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .. import sets
from ..step import StepProblem
from . import ipm_kernels as kern
from .clarabel import _stacked


class LMIGroup:
    """The LMI blocks of one kind: C (k, p, p, nz) coefficients (``shared``: one (p, p, nz)
    tensor for all blocks), Z (k·nz, N), z0 (k, nz); each block's rows of Z are written as
    ``E_i x[cols_i]`` over its nl local unknowns ``cols (k, nl)``, E_i by the nonzeros of its
    rows (``ecol, evals (k, nz, w)``), for the compiled kernels. ``kind`` ("upper" or "lower")
    and ``idx`` (k,), the blocks' tet numbers, name the blocks for a start from an earlier
    solve's iterate (:func:`.ipm_start.state_start`)."""

    def __init__(self, C: np.ndarray, shared: bool, Z: sp.csr_matrix, z0: np.ndarray,
                 kind: str = "", idx: np.ndarray | None = None):
        self.C, self.shared = np.ascontiguousarray(C), shared
        self.kind = kind
        self.p, self.nz = C.shape[-3], C.shape[-1]
        self.Z = sp.csr_matrix(Z)
        self.Z.sum_duplicates()  # canonical: sorted rows, each column once
        self.k = self.Z.shape[0] // self.nz
        self.z0 = np.ascontiguousarray(z0.reshape(self.k, self.nz), dtype=float)
        self.idx = np.arange(self.k) if idx is None else np.asarray(idx, dtype=np.int64)
        self._local()
        self._sparse_C()

    def _sparse_C(self):
        """Nonzero lists of the coefficient matrices C_a for the compiled Schur kernel."""
        Cb = self.C[None] if self.shared else self.C
        pattern = np.any(Cb != 0, axis=0)  # (p, p, nz)
        t = int(pattern.sum(axis=(0, 1)).max())
        rows = -np.ones((self.nz, t), dtype=np.int64)
        cols = -np.ones((self.nz, t), dtype=np.int64)
        vals = np.zeros((Cb.shape[0], self.nz, t))
        for a in range(self.nz):  # nz ≤ 10 coordinates, not a loop over blocks
            r, c = np.nonzero(pattern[:, :, a])
            rows[a, :len(r)], cols[a, :len(r)] = r, c
            vals[:, a, :len(r)] = Cb[:, r, c, a]
        self.c_rows, self.c_cols, self.c_vals = rows, cols, vals

    def _local(self):
        Z = self.Z
        self.cols, self.ecol, self.evals = kern.local_columns(Z.indptr.astype(np.int64), Z.indices.astype(np.int64),
                                                              Z.data.astype(float), self.nz, self.k)
        self.nl = self.cols.shape[1]
        if self.nl < 256:   # local column numbers (< nl) as bytes: the kernels stream less
            self.ecol = self.ecol.astype(np.uint8)
        self.N = Z.shape[1]
        self.cols_flat = self.cols.reshape(-1)

    def M(self, d: np.ndarray, affine: bool = True) -> np.ndarray:
        """The blocks' matrices Σ_a C_a (Z_i d + z0_i)_a (k, p, p) (without z0: ``affine=False``)."""
        return kern.block_matrices(self.c_rows, self.c_cols, self.c_vals, self.shared, self.ecol,
                                   self.evals, self.cols, self.z0, np.ascontiguousarray(d, dtype=float), affine, self.p)

    def adjoint(self, U: np.ndarray) -> np.ndarray:
        """Zᵀ [tr(C_a U_i)]_ia: the x-space image of block matrices ``U (k, p, p)``."""
        w = kern.block_adjoint(self.c_rows, self.c_cols, self.c_vals, self.shared, self.ecol,
                               self.evals, self.nl, np.ascontiguousarray(U, dtype=float))
        out = np.zeros(self.N)
        kern.scatter_add(out, self.cols_flat, w.reshape(-1))
        return out

    def local_schur(self, G: np.ndarray) -> np.ndarray:
        """The lower triangle of Eᵀ H E per block, packed by rows (k, nl(nl+1)/2),
        (H_i)_ab = tr(C_a G_i C_b G_i), G = W_nt⁻¹."""
        return kern.local_schur(self.c_rows, self.c_cols, self.c_vals, self.shared,
                                np.ascontiguousarray(G), self.ecol, self.evals, self.nl)


def lmi_groups(problem: StepProblem, x_ref: np.ndarray, margin: float) -> list[LMIGroup]:
    """The upper and lower LMI groups of ``problem`` relative to x_ref, bounds tightened by
    ``margin`` (Γ → (1 − margin) Γ, γ → (1 + margin) γ)."""
    d = problem.d
    out = []
    for b, factor in ((problem.upper, 1.0 - margin), (problem.lower, 1.0 + margin)):
        if b is None or not len(b.idx):
            continue
        k = len(b.idx)
        Z, z0 = _stacked(problem, b)
        z0 = (z0 + Z @ x_ref).reshape(k, d * d + 1)
        scale = np.ones(d * d + 1)
        scale[-1] = factor
        Z = sp.diags(np.tile(scale, k)) @ sp.csr_matrix(Z)
        if b is problem.upper:
            out.append(LMIGroup(sets.upper_lmi_coefficients(d), True, Z, z0 * scale, "upper", b.idx))
        else:
            C = sets.lower_lmi_coefficients(problem.rotations()[b.idx])
            out.append(LMIGroup(np.ascontiguousarray(C), False, Z, z0 * scale, "lower", b.idx))
    return out
