"""The reduced Newton system of the interior point: K = P + Σ_i Z_iᵀ H_i Z_i + Ainᵀ D Ain (N×N).

With the Nesterov-Todd scaling W_i of each block eliminated (Vandenberghe, CVXOPT ``coneqp``),
the Newton system of the step problem reduces to K Δd = r with

    (H_i)_ab = tr(C_a W_i⁻¹ C_b W_i⁻¹),     D = diag(y/s) on the linear rows,

whose sparsity is that of the cage's vertex adjacency. :class:`NewtonAssembler` writes K's lower
triangle on a pattern fixed once per problem; :class:`BorderedFactor` factors it (sparse
Cholesky, :mod:`.spd`, with a few dense columns split off where SuperLU is the factor).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from . import ipm_kernels as kern
from .spd import SPDFactor


class NewtonAssembler:
    """The lower triangle of K = P + Σ_groups Σ_i Z_iᵀ H_i Z_i + Ainᵀ D Ain, in CSC on a pattern
    fixed once (CHOLMOD reads only the lower triangle: :mod:`.spd`).

    The pattern is the union of P's, every block's local unknowns × local unknowns and the
    linear rows' pairs, built by sparse products of incidence matrices; every contribution's
    position in it is found once by a compiled binary search (−1 for the entries above the
    diagonal), and each iteration scatters the blocks' local matrices into the data array with
    one compiled pass per group."""

    def __init__(self, P: sp.csr_matrix, groups: list, Ain: sp.csr_matrix | None, N: int):
        Pc = sp.tril(P).tocoo()
        pattern = abs(sp.csc_matrix(P)) + sp.identity(N, format="csc")
        # groups over the same blocks (the upper and lower LMIs of one working set) share
        # their local column lists, hence their positions: computed once
        g_src = []
        for g in groups:
            same = next((j for j, h in enumerate(groups[:len(g_src)]) if h.cols.shape == g.cols.shape
                         and np.array_equal(h.cols, g.cols)), None)
            g_src.append(same)
            if same is None:
                inc = sp.csr_matrix((np.ones(g.cols.size), (np.repeat(np.arange(g.k), g.nl), g.cols.ravel())),
                                    shape=(g.k, N))
                pattern = pattern + (inc.T @ inc).tocsc()
        self.Ain = Ain
        if Ain is not None:
            # Ainᵀ D Ain = Σ_r D_r a_r a_rᵀ: every (i, j) pair of a row's nonzeros, with its row
            A = sp.csr_matrix(Ain)
            absA = abs(A)
            pattern = pattern + (absA.T @ absA).tocsc()
            rid = np.repeat(np.arange(A.shape[0]), np.diff(A.indptr))
            rep = np.diff(A.indptr)[rid]                 # each nonzero pairs with its row's
            pi = np.repeat(np.arange(A.nnz), rep)
            pj = A.indptr[rid[pi]] + np.arange(len(pi)) - np.repeat(np.cumsum(rep) - rep, rep)
            low = A.indices[pi] >= A.indices[pj]
            pi, pj = pi[low], pj[low]
            self.in_row, self.in_coef = rid[pi], A.data[pi] * A.data[pj]
        pattern = sp.csc_matrix(sp.tril(pattern))
        pattern.sort_indices()
        self.N, self.nnz = N, pattern.nnz
        self.indices = pattern.indices.astype(np.int32)
        self.indptr = pattern.indptr.astype(np.int32)
        ip, ix = pattern.indptr.astype(np.int64), pattern.indices.astype(np.int64)

        def pos(r, c):
            r = np.ascontiguousarray(r, dtype=np.int64)
            c = np.ascontiguousarray(c, dtype=np.int64)
            out = kern.csc_positions(ip, ix, r, c)
            out[r < c] = -1     # above the diagonal: not stored
            return out

        self.P_data = np.bincount(pos(Pc.row, Pc.col), Pc.data, minlength=self.nnz).astype(float)
        # positions of every distinct column list; g_of[j]: the one group j scatters to
        self.g_pos, self.g_of = [], []
        for g, same in zip(groups, g_src):
            if same is not None:
                self.g_of.append(self.g_of[same])
                continue
            # packed entry (c, e), e ≤ c, of a block's local matrix: row cols[i, c], column
            # cols[i, e], on or below the diagonal since a block's columns are sorted (padding
            # repeats the first column and carries zeros)
            self.g_of.append(len(self.g_pos))
            self.g_pos.append(kern.block_positions(ip, ix, g.cols).reshape(-1))
        if Ain is not None:
            self.in_pos = pos(A.indices[pi], A.indices[pj])
        self.diag_pos = pos(np.arange(N), np.arange(N))

    def matrix(self, locals_: list, Din: np.ndarray | None, reg: float) -> sp.csc_matrix:
        """The lower triangle of K (CSC) from the groups' packed local lower triangles
        (k, nl(nl+1)/2, :meth:`.ipm_blocks.LMIGroup.local_schur`)."""
        data = self.P_data.copy()
        for j, L in zip(self.g_of, locals_):
            kern.scatter_add(data, self.g_pos[j], np.ascontiguousarray(L).reshape(-1))
        if self.Ain is not None and Din is not None:
            data += np.bincount(self.in_pos, self.in_coef * Din[self.in_row], minlength=self.nnz)
        data[self.diag_pos] += reg
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.N, self.N))


class BorderedFactor:
    """Solve K y = r for sparse SPD K, given by its lower triangle (CSC), whose few dense
    columns (a bound variable shared by every block, like the bsi scale s) are split off:
    K = [[A, B], [Bᵀ, C]] with A sparse, factored by :class:`.spd.SPDFactor` (PARDISO, CHOLMOD
    or SuperLU), and the small dense Schur complement C − Bᵀ A⁻¹ B by
    Cholesky. A dense column makes SuperLU's factor several times costlier. CHOLMOD and PARDISO
    order it last themselves, where it adds one row to L, and are faster on the whole matrix
    than split: they get it whole (``split`` None: split for SuperLU only). The split and the symbolic
    analysis are made once; ``refactor`` takes new values on the same pattern (every iteration
    of one solve). ``ordering``: the sparse factor's fill-reducing ordering (None: SPDFactor's
    default); the property ``ordering``, the one the analysis used."""

    def __init__(self, K: sp.csc_matrix, dense_factor: float = 10.0, split: bool | None = None,
                 ordering: str | None = None):
        from . import spd

        K = sp.csc_matrix(K)
        n = K.shape[0]
        if split is None:
            split = spd.default_backend() == "superlu"
        # degree of each unknown in the full symmetric pattern: its column and its row of the
        # lower triangle, the diagonal counted once
        deg = np.diff(K.indptr) + np.bincount(K.indices, minlength=n) - 1
        dense = (deg > max(64.0, dense_factor * float(np.median(deg))) if n > 64 and split
                 else np.zeros(n, bool))
        self.d_idx, self.s_idx = np.flatnonzero(dense), np.flatnonzero(~dense)
        self.spd = None
        self._ordering = ordering   # the sparse factor's (None: SPDFactor's default)
        self._pattern = (K.indptr.copy(), K.indices.copy())
        if len(self.d_idx):
            # the three parts' values are fixed positions in K's data: found once by slicing a
            # copy of K that holds positions as values (K's pattern is fixed for the solve).
            # A principal submatrix of a lower triangle is a lower triangle; an entry of B or C
            # lies in K's column or row of the dense unknown, whichever is below the diagonal
            Kp = sp.csc_matrix((np.arange(K.nnz, dtype=float) + 1.0, K.indices, K.indptr), shape=K.shape)
            A = Kp[self.s_idx][:, self.s_idx].tocsc()
            A.sort_indices()
            self._A = (A.indices, A.indptr, A.shape, A.data.astype(np.int64) - 1)
            Kt = Kp.T.tocsc()
            self._B = ((Kp[self.s_idx][:, self.d_idx] + Kt[self.s_idx][:, self.d_idx]).toarray()
                       .astype(np.int64) - 1)
            Cl = Kp[self.d_idx][:, self.d_idx].toarray()
            self._C = (Cl + np.tril(Cl, -1).T).astype(np.int64) - 1
        self.refactor(K)

    @property
    def ordering(self) -> str | None:
        return None if self.spd is None else self.spd.ordering

    def same_pattern(self, K: sp.csc_matrix) -> bool:
        return (K.shape[0] + 1 == len(self._pattern[0]) and K.nnz == len(self._pattern[1])
                and np.array_equal(K.indptr, self._pattern[0]) and np.array_equal(K.indices, self._pattern[1]))

    @staticmethod
    def _take(data: np.ndarray, pos: np.ndarray) -> np.ndarray:
        out = np.zeros(pos.shape)
        has = pos >= 0
        out[has] = data[pos[has]]
        return out

    def refactor(self, K: sp.csc_matrix) -> "BorderedFactor":
        K = sp.csc_matrix(K)
        if not self.same_pattern(K):
            raise ValueError("BorderedFactor.refactor: K's pattern differs from the factored one")
        if len(self.d_idx):
            ind, ptr, shape, pos = self._A
            A = sp.csc_matrix((K.data[pos], ind, ptr), shape=shape)
        else:
            A = K
        if self.spd is None:
            self.spd = SPDFactor(A, lower=True, ordering=self._ordering)
        else:
            self.spd.refactor(A)
        if len(self.d_idx):
            B = self._take(K.data, self._B)
            C = self._take(K.data, self._C)
            self.AiB = self.spd.solve(B)
            self.Sc = np.linalg.cholesky(C - B.T @ self.AiB)
            self.B = B
        return self

    def solve(self, r: np.ndarray) -> np.ndarray:
        if not len(self.d_idx):
            return self.spd.solve(r)
        y = self.spd.solve(r[self.s_idx])
        z = r[self.d_idx] - self.B.T @ y
        x2 = np.linalg.solve(self.Sc.T, np.linalg.solve(self.Sc, z))
        out = np.empty_like(r)
        out[self.s_idx] = y - self.AiB @ x2
        out[self.d_idx] = x2
        return out
