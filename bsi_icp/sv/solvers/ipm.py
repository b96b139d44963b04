"""A primal-dual interior point method built for the StepProblem: many tiny LMIs, one sparse x.

The step problem (paper eq. 12) in conic form, relative to a reference point x_ref (x = x_ref + d),

    minimize ½dᵀPd + q'ᵀd   s.t.   s_i = M_i(d) ⪰ 0  (one 6×6 upper and one 3×3 lower LMI per
                                   bounded tet),  s_ℓ = bin − Ain x ≥ 0,  fixed unknowns d_F,

with M_i(d) = Σ_a C_ia (Z_i d + z0_i)_a the block's matrix (``sets.upper_lmi_coefficients`` and
``sets.lower_lmi_coefficients``; z_i = [vec A_i; bound_i] as in the clarabel backend).

Generic interior point solvers (Clarabel) factor the full KKT system, whose cone part has one
dense 21×21 (6×6 LMI) and one 6×6 (3×3 LMI) block per tet: 27 rows per tet plus their coupling,
about 80 000 rows for a 3 000-tet cage. Here the cone variables are eliminated first, as in
Vandenberghe's CVXOPT ``coneqp``: with the Nesterov-Todd scaling W_i of each block, the Newton
system reduces to one N×N matrix

    K = P + Σ_i Z_iᵀ H_i Z_i + Ainᵀ diag(y/s) Ain,      (H_i)_ab = tr(C_a W_i⁻¹ C_b W_i⁻¹),

whose sparsity is that of the cage's vertex adjacency (a 10×10 H_i per block, computed for all
blocks at once by a compiled kernel), factored once per iteration (:mod:`.spd`: PARDISO's or
CHOLMOD's supernodal Cholesky with its ordering analysed once per pattern; SuperLU without
either) and used twice (Mehrotra predictor and corrector).

NT scaling per block (CVXOPT, §4.2 of "The CVXOPT linear and quadratic cone program solvers"):
with Cholesky factors S = L_s L_sᵀ, Y = L_y L_yᵀ and the SVD L_yᵀ L_s = U Λ Vᵀ,
R = L_s V Λ^{-1/2} gives Rᵀ Y R = R⁻¹ S R⁻ᵀ = Λ, W(u) = Rᵀ u R and W_nt = R Rᵀ.

Each iteration is Mehrotra's predictor-corrector, with two changes for many small cones:
σ = (1 − α_aff)³ takes α_aff as the ``aff_quantile`` quantile of the blocks' own affine steps,
not their minimum, and up to ``correctors`` Gondzio centrality correctors follow on the same
factor, pushing the blocks whose trial products λ∘λ leave [0.1σμ, 10σμ] back into that band
(:func:`.ipm_kernels.centrality_correction`); a corrector is kept when it lengthens the step
by a tenth of what it aimed at. On large cages the minimum step is held back by a tail of a few
badly centred blocks, which the quantile and the correctors leave out or repair. Correctors are
tried when the factor has at least ``corr_fill`` nonzeros per column (a factorization then
costs hundreds of solves), so not on the registrations' cages of up to about 6 000 tets, where
they cost time (docs/solver.md, "Structured interior point").

The iterates stay in the interior of the cones (step to 99 % of the boundary); the method
stops when the relative primal and dual residuals are ≤ ``tol`` and the gap, which bounds
f(x) − f*, is ≤ ``opt_tol`` relative to the full objective f(x), or ≤ ``tol`` relative to the
objective in d and ≤ ``fgap_max`` relative to f(x). Selection
equalities (hard handles) are eliminated; a problem with general equalities raises SolverError
so that the caller can use clarabel.

A solve can hand an interior iterate to a later solve of the same problem with more blocks
(``state_gap``, :func:`_state_start`): the active-set backend's second relaxation of a round
starts there instead of at the first one's minimizer, on the cone boundary.
"""

from __future__ import annotations

import functools
import time

import numpy as np
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from ...errors import SolverError
from .. import sets
from ..step import StepProblem, StepResult
from .clarabel import _stacked, reference_point
from .spd import SPDFactor


class _Group:
    """The LMI blocks of one kind: C (k, p, p, nz) coefficients (``shared``: one (p, p, nz)
    tensor for all blocks), Z (k·nz, N), z0 (k, nz); each block's rows of Z are written as
    ``E_i x[cols_i]`` over its nl local unknowns ``cols (k, nl)``, E_i by the nonzeros of its
    rows (``ecol, evals (k, nz, w)``), for the compiled kernels. ``kind`` ("upper" or "lower")
    and ``idx`` (k,), the blocks' tet numbers, name the blocks for a start from an earlier
    solve's iterate (:func:`_state_start`)."""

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
        from . import ipm_kernels as kern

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
        from . import ipm_kernels as kern

        return kern.block_matrices(self.c_rows, self.c_cols, self.c_vals, self.shared, self.ecol,
                                   self.evals, self.cols, self.z0, np.ascontiguousarray(d, dtype=float), affine, self.p)

    def adjoint(self, U: np.ndarray) -> np.ndarray:
        """Zᵀ [tr(C_a U_i)]_ia: the x-space image of block matrices ``U (k, p, p)``."""
        from . import ipm_kernels as kern

        w = kern.block_adjoint(self.c_rows, self.c_cols, self.c_vals, self.shared, self.ecol,
                               self.evals, self.nl, np.ascontiguousarray(U, dtype=float))
        out = np.zeros(self.N)
        kern.scatter_add(out, self.cols_flat, w.reshape(-1))
        return out

    def local_schur(self, G: np.ndarray) -> np.ndarray:
        """The lower triangle of Eᵀ H E per block, packed by rows (k, nl(nl+1)/2),
        (H_i)_ab = tr(C_a G_i C_b G_i), G = W_nt⁻¹."""
        from . import ipm_kernels as kern

        return kern.local_schur(self.c_rows, self.c_cols, self.c_vals, self.shared,
                                np.ascontiguousarray(G), self.ecol, self.evals, self.nl)


class _Assembler:
    """The lower triangle of K = P + Σ_groups Σ_i Z_iᵀ H_i Z_i + Ainᵀ D Ain, in CSC on a pattern
    fixed once (CHOLMOD reads only the lower triangle: :mod:`.spd`).

    The pattern is the union of P's, every block's local unknowns × local unknowns and the
    linear rows' pairs, built by sparse products of incidence matrices; every contribution's
    position in it is found once by a compiled binary search (−1 for the entries above the
    diagonal), and each iteration scatters the blocks' local matrices into the data array with
    one compiled pass per group."""

    def __init__(self, P: sp.csr_matrix, groups: list, Ain: sp.csr_matrix | None, N: int):
        from . import ipm_kernels as kern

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
        (k, nl(nl+1)/2, :meth:`_Group.local_schur`)."""
        from . import ipm_kernels as kern

        data = self.P_data.copy()
        for j, L in zip(self.g_of, locals_):
            kern.scatter_add(data, self.g_pos[j], np.ascontiguousarray(L).reshape(-1))
        if self.Ain is not None and Din is not None:
            data += np.bincount(self.in_pos, self.in_coef * Din[self.in_row], minlength=self.nnz)
        data[self.diag_pos] += reg
        return sp.csc_matrix((data, self.indices, self.indptr), shape=(self.N, self.N))


def _groups(problem: StepProblem, x_ref: np.ndarray, margin: float) -> list[_Group]:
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
            out.append(_Group(sets.upper_lmi_coefficients(d), True, Z, z0 * scale, "upper", b.idx))
        else:
            C = sets.lower_lmi_coefficients(problem.rotations()[b.idx])
            out.append(_Group(np.ascontiguousarray(C), False, Z, z0 * scale, "lower", b.idx))
    return out


class BorderedFactor:
    """Solve K y = r for sparse SPD K, given by its lower triangle (CSC), whose few dense
    columns (a bound variable shared by every block, like the bsi scale s) are split off:
    K = [[A, B], [Bᵀ, C]] with A sparse, factored by :class:`.spd.SPDFactor` (PARDISO, CHOLMOD
    or SuperLU), and the small dense Schur complement C − Bᵀ A⁻¹ B by
    Cholesky. A dense column makes SuperLU's factor several times costlier. CHOLMOD and PARDISO
    order it last themselves, where it adds one row to L, and are faster on the whole matrix
    than split: they get it whole (``split`` None: split for SuperLU only). The split and the symbolic
    analysis are made once; ``refactor`` takes new values on the same pattern (every iteration
    of one solve)."""

    def __init__(self, K: sp.csc_matrix, dense_factor: float = 10.0, split: bool | None = None):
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
            self.spd = SPDFactor(A, lower=True)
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


@functools.lru_cache(maxsize=None)
def _pairs(p: int) -> np.ndarray:
    """The Jacobi kernels' parallel ordering for p×p blocks (:func:`.ipm_kernels.round_robin`)."""
    from . import ipm_kernels as kern

    return kern.round_robin(p)


def _nt_scaling(S: np.ndarray, Y: np.ndarray):
    """Batched NT scaling of PD blocks: (Rinv, lam, G) with Rᵀ Y R = R⁻¹ S R⁻ᵀ = diag(lam),
    G = Rinvᵀ Rinv = W_nt⁻¹ (compiled, :mod:`.ipm_kernels`)."""
    from . import ipm_kernels as kern

    Rinv, lam, G, ok = kern.nt_scaling(np.ascontiguousarray(S), np.ascontiguousarray(Y), _pairs(S.shape[-1]))
    if not ok.all():
        raise np.linalg.LinAlgError("NT scaling: a block left the cone interior")
    return Rinv, lam, G


def _max_step(lam: np.ndarray, D: np.ndarray, alpha: float = 1.0) -> float:
    """Largest α' ≤ ``alpha`` with diag(lam) + α' D ⪰ 0 for every block (D symmetric,
    (k, p, p)); never longer than the true step, at most 1e-4 shorter (relative)."""
    from . import ipm_kernels as kern

    if D.shape[0] == 0:
        return alpha
    emin = kern.min_scaled_eig(lam, np.ascontiguousarray(D), alpha, _pairs(D.shape[-1]))
    return alpha if emin >= -1.0 / alpha else -1.0 / emin


def lower_rotations(problem: StepProblem) -> np.ndarray | None:
    """The rotations R_j of ``problem``'s lower blocks (k, 3, 3), None without lower blocks;
    results carry them in ``info['warm']['R']`` for :func:`mean_turn` in the next round."""
    if problem.lower is None or not len(problem.lower.idx):
        return None
    return problem.rotations()[problem.lower.idx].copy()


def mean_turn(problem: StepProblem, R_old: np.ndarray | None) -> float:
    """Mean geodesic angle (radians) between the rotations of ``problem``'s lower blocks and
    ``R_old`` (the same blocks' rotations in an earlier round); 0 when either is missing."""
    R = lower_rotations(problem)
    if R_old is None or R is None or R_old.shape != R.shape:
        return 0.0
    c = np.clip((np.einsum("kij,kij->k", R_old, R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.arccos(c).mean())


def _sym(A):
    return 0.5 * (A + A.transpose(0, 2, 1))


def _lifted(M: np.ndarray, floor: float, lmin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(S, S⁻¹) for blocks ``M (k, p, p)`` with each block's eigenvalues raised by
    max(0, floor − λmin) (``lmin``: the blocks' least eigenvalues, computed if not given); both
    exactly symmetric, as the iteration's updates keep them."""
    if lmin is None:
        lmin = np.linalg.eigvalsh(M)[:, 0]
    S = _sym(M + np.maximum(0.0, floor - lmin)[:, None, None] * np.eye(M.shape[-1]))
    return S, _sym(np.linalg.inv(S))


def _state_record(groups: list, x: np.ndarray, S: list, Y: list, s_in: np.ndarray, y_in: np.ndarray,
                  mu: float, mag: float) -> dict:
    """An interior iterate as ``info['state']``: x, the blocks' S and Y by kind with their tet
    numbers (sorted), the linear rows' s and y, and μ; duals and μ in the problem's own
    objective scale (the solve scales it by 1/``mag``)."""
    blocks = {}
    for g, s, y in zip(groups, S, Y):
        order = np.argsort(g.idx, kind="stable")
        blocks[g.kind] = (g.idx[order], s[order], y[order] * mag)
    return {"x": x.copy(), "mu": mu * mag, "blocks": blocks, "s_in": s_in.copy(), "y_in": y_in * mag}


def _state_start(state: dict, groups: list, d: np.ndarray, free: np.ndarray, x_ref: np.ndarray, mag: float,
                 Ain: sp.csr_matrix | None, hin: np.ndarray):
    """Start (d, S, Y, s_in, y_in) at the iterate ``state`` (:func:`_state_record`) of an earlier
    solve of the same problem on fewer blocks (the previous relaxation of an active-set round).
    The blocks it holds keep their S and Y; a new block starts at its slack M_i(d) at that
    iterate, with eigenvalues raised to √μ, and Y_i = μ S_i⁻¹ (central); the linear rows keep
    theirs when their number is the same. A second relaxation started so takes fewer iterations
    than one started at the first relaxation's minimizer (docs/solver.md, "Working set")."""
    d = d.copy()
    d[free] = (np.asarray(state["x"], dtype=float) - x_ref)[free]
    mu = float(state["mu"]) / mag
    floor = np.sqrt(mu)
    S, Y = [], []
    for g in groups:
        Sg = g.M(d)
        Yg = np.empty_like(Sg)
        new = np.ones(g.k, dtype=bool)
        kept = state["blocks"].get(g.kind)
        if kept is not None and len(kept[0]):
            idx, Sk, Yk = kept
            pos = np.minimum(np.searchsorted(idx, g.idx), len(idx) - 1)
            hit = idx[pos] == g.idx
            Sg[hit], Yg[hit] = Sk[pos[hit]], Yk[pos[hit]] / mag
            new = ~hit
        if new.any():
            Sn, Sinv = _lifted(Sg[new], floor)
            Sg[new], Yg[new] = Sn, mu * Sinv
        S.append(Sg), Y.append(Yg)
    if Ain is None:
        return d, S, Y, np.zeros(0), np.zeros(0)
    if state.get("s_in") is not None and len(state["s_in"]) == len(hin):
        return d, S, Y, np.array(state["s_in"], dtype=float), np.asarray(state["y_in"], dtype=float) / mag
    s_in = np.maximum(hin - Ain @ d, floor)
    return d, S, Y, s_in, mu / s_in


class IPMSolver:
    """``solve(problem, warm=None) -> StepResult``: the structured primal-dual interior point.

    ``threads``: numba threads for the block kernels (None: all; with CHOLMOD, 1 below
    ``THREADS_MIN`` LMI blocks, where the factorization dominates and numba's threads beside
    OpenBLAS's cost more than they save). PARDISO runs on numba's OpenMP runtime, and there all
    threads throughout are as fast or faster.
    ``tol``: relative primal/dual residual and gap (objective scaled to order one, relative to
    the warm iterate, as in the clarabel backend); ``opt_tol``: the solve also stops once the
    gap, which bounds f(x) − f*, is this small relative to |f(x)| (warm rounds, where the
    objective in d is far below f, and a relative gap in d would ask for more iterations than f
    needs). ``fgap_max``: a gap ≤ ``tol`` relative to the objective in d stops the solve only
    when it is also this small relative to |f(x)|, so that a cold round whose objective falls by
    orders of magnitude does not stop visibly above f*.
    ``correctors``, ``aspire``, ``beta``, ``gain``, ``aff_quantile``, ``corr_fill``: the
    centrality correctors (at most ``correctors`` per iteration, each aiming at the step
    α + ``aspire``, band ``beta`` × σμ, kept when the step grows by ``gain`` of the aim), the
    quantile of the blocks' affine steps that sets σ, and the factor's nonzeros per column
    from which correctors are tried (module docstring).
    ``margin``: relative tightening of the block bounds so that the residual left at ``tol``
    cannot put a block outside its bound.
    ``start_shift``: the least eigenvalue the starting slacks are shifted up to (None: 1e-2 from
    a warm iterate, which keeps it, 0.5 from a cold start or after the rotations turned by more
    than ``cold_turn``; see :meth:`_start_shift`: a cold start far inside, a warm one near the
    iterate it keeps).
    ``state_gap``: with ``warm['keep_state']`` the solve returns in ``info['state']`` its iterate
    at the first iteration whose relative gap is ≤ this (None if none was); passed back as
    ``warm['state']`` to a solve of the same problem with more blocks, the solve starts there
    (:func:`_state_start`), and from the warm x alone if that start fails or has not converged
    in ``state_max_iter`` iterations. The active-set backend does this between the relaxations
    of one round; too small a ``state_gap`` starts too near the boundary. Between rounds (new
    rotations, or a new objective and bound in registration) the same start takes more
    iterations than the floor, so it is used within a round only.
    """

    name = "ipm"
    THREADS_MIN = 4000  # LMI blocks

    def __init__(self, tol: float = 1e-8, opt_tol: float = 1e-7, max_iter: int = 80, margin: float = 1e-7,
                 step: float = 0.99, verbose: bool = False, dual_scale: float = 1.0, mu_min: float = 1e-2,
                 threads: int | None = None, start_shift: float | None = None, cold_turn: float = 0.3,
                 correctors: int = 3, aspire: float = 0.3, beta: tuple = (0.1, 10.0), gain: float = 0.1,
                 aff_quantile: float = 0.01, corr_fill: float = 400.0, fgap_max: float = 1e-4,
                 state_gap: float = 1e-2, state_max_iter: int = 25):
        self.tol, self.max_iter, self.margin, self.step, self.verbose = tol, max_iter, margin, step, verbose
        self.opt_tol, self.fgap_max, self.state_gap = opt_tol, fgap_max, state_gap
        self.state_max_iter = state_max_iter
        self.start_shift, self.cold_turn = start_shift, cold_turn
        self.dual_scale, self.mu_min, self.threads = dual_scale, mu_min, threads
        self.correctors, self.aspire, self.beta, self.gain = int(correctors), float(aspire), tuple(beta), float(gain)
        self.aff_quantile, self.corr_fill = float(aff_quantile), float(corr_fill)
        self._factor = None  # the last solve's BorderedFactor, reused on the same pattern

    def solve(self, problem: StepProblem, warm=None) -> StepResult:
        # The compiled kernels use numba's threads; BLAS threads beside them (einsum, SuperLU)
        # only contend for the same cores, so they are limited to one.
        import numba
        from threadpoolctl import threadpool_limits

        before = numba.get_num_threads()
        blocks = sum(len(b.idx) for b in (problem.upper, problem.lower) if b is not None)
        from . import spd

        small = blocks < self.THREADS_MIN and spd.default_backend() == "cholmod"
        want = self.threads if self.threads is not None else (1 if small else before)
        numba.set_num_threads(max(1, min(int(want), numba.config.NUMBA_NUM_THREADS)))
        try:
            with threadpool_limits(limits={"libscipy_openblas": 1}):
                try:
                    return self._solve(problem, warm)
                except SolverError:
                    if not (isinstance(warm, dict) and warm.get("state") is not None):
                        raise
                    # a start from an earlier iterate that fails is retried from its x alone
                    res = self._solve(problem, {k: v for k, v in warm.items() if k != "state"})
                    res.info["state_start"] = "failed; restarted from x"
                    return res
        finally:
            numba.set_num_threads(before)

    def _start_shift(self, problem: StepProblem, warm, warm_x: bool) -> float:
        """The starting slacks' floor: ``start_shift`` if set; else ``warm['start_shift']``;
        else 0.5 from a cold start or when the rotations turned by more than ``cold_turn``
        (mean geodesic angle, radians) since the warm iterate's round (``warm['R']``), 1e-2
        otherwise. A warm iterate near the boundary of cones that moved far only shortens the
        first steps, so after a large turn the start is moved as far inside as a cold one."""
        if self.start_shift is not None:
            return self.start_shift
        if not warm_x:
            return 0.5
        if "start_shift" in warm:
            return float(warm["start_shift"])
        if mean_turn(problem, warm.get("R")) > self.cold_turn:
            return 0.5
        return 1e-2

    def _solve(self, problem: StepProblem, warm=None) -> StepResult:
        t0 = time.perf_counter()
        N = problem.N
        x_ref = reference_point(problem, warm)
        warm_x = x_ref is not None
        if x_ref is None:
            x_ref = np.zeros(N)
        # ---- equalities: only selections (hard handles) are eliminated
        fixed = np.zeros(N, dtype=bool)
        d = np.zeros(N)
        if problem.Aeq is not None and problem.Aeq.shape[0]:
            A = sp.csr_matrix(problem.Aeq)
            A.eliminate_zeros()
            if np.any(np.diff(A.indptr) != 1):
                raise SolverError("ipm: general equality constraints are not supported; use clarabel")
            cols = A.indices
            fixed[cols] = True
            d[cols] = np.asarray(problem.beq, dtype=float) / A.data - x_ref[cols]
        free = np.flatnonzero(~fixed)
        # ---- objective, relative to x_ref and scaled to order one
        P = sp.csr_matrix(problem.P)
        q = np.asarray(problem.q, dtype=float) + P @ x_ref
        mag = max(np.abs(P.data).max() if P.nnz else 0.0, np.abs(q).max() if N else 0.0, 1e-300)
        P, q = P / mag, q / mag
        f_ref = problem.objective(x_ref) / mag    # f(x_ref + d) = mag (f_ref + ½dᵀPd + qᵀd)
        groups = _groups(problem, x_ref, self.margin)
        Ain = sp.csr_matrix(problem.Ain) if problem.Ain is not None and problem.Ain.shape[0] else None
        hin = (np.asarray(problem.bin, dtype=float) - Ain @ x_ref) if Ain is not None else np.zeros(0)
        deg = sum(g.k * g.p for g in groups) + len(hin)
        if deg == 0:
            raise SolverError("ipm: the problem has no cone constraint; use the direct backend")
        # ---- start: an earlier solve's iterate (the previous relaxation of the same round), or
        # the slacks at the reference point pushed into the interior with central duals
        state = warm.get("state") if isinstance(warm, dict) else None
        if state is not None and len(state.get("x", ())) != N:
            state = None
        if state is not None:
            d, S, Y, s_in, y_in = _state_start(state, groups, d, free, x_ref, mag, Ain, hin)
        else:
            S = [g.M(d) for g in groups]
            # blocks below a floor are shifted up to it; the floor grows with the worst violation
            # (CVXOPT shifts every slack by 1 + the violation; a per-block shift keeps a warm start)
            lmins = [np.linalg.eigvalsh(s)[:, 0] for s in S]
            shift = self._start_shift(problem, warm, warm_x)
            floor = max(shift, 0.5 * max(0.0, -min((float(l.min()) for l in lmins), default=0.0)))
            # duals on the central path of the start, Y = μ_g S⁻¹ (S Y = μ_g I in every block of group g)
            lifted = [_lifted(s, floor, l) for s, l in zip(S, lmins)]
            S, Y = [a for a, _ in lifted], [b for _, b in lifted]
            s_in = np.maximum(hin - (Ain @ d if Ain is not None else 0.0), 1e-2) if Ain is not None else np.zeros(0)
            y_in = 1.0 / s_in
            # one dual scale per group (upper LMIs, lower LMIs, linear rows), fitted by bounded least
            # squares to the stationarity residual P d + q − Σ adj(Y): a bound variable shared by
            # every block (the bsi scale s) sees the sum of all blocks of a group, so one scale for
            # all groups leaves a dual residual of the order of the number of tets on it
            cols_ = [-g.adjoint(y)[free] for g, y in zip(groups, Y)]
            if Ain is not None:
                cols_.append((Ain.T @ y_in)[free])
            A_ = np.column_stack(cols_)
            lo, hi = self.mu_min, max(1e2, 10.0 * self.mu_min)
            if len(free):
                cn = np.maximum(np.linalg.norm(A_, axis=0), 1e-300)   # columns scaled to unit norm
                sol = lsq_linear(A_ / cn, -(P @ d + q)[free], bounds=(lo * cn, hi * cn), method="bvls")
                mus = np.clip(sol.x / cn, lo, hi) * self.dual_scale
            else:
                mus = np.full(A_.shape[1], lo * self.dual_scale)
            Y = [m_ * y for m_, y in zip(mus, Y)]
            if Ain is not None:
                y_in = mus[-1] * y_in
            if self.verbose:
                print(f"ipm start mus {mus} floor {floor:.2e} |q| {np.abs(q[free]).max():.2e}")
        hscale = max(1.0, max((np.abs(g.z0).max() for g in groups), default=0.0),
                     np.abs(hin).max(initial=0.0))
        qscale = max(1.0, np.abs(q[free]).max(initial=0.0))
        reg = 1e-13 * max(1.0, np.abs(P.diagonal()).max(initial=0.0))
        status, it, history, n_corr = "max_iter", 0, [], 0
        keep_state = isinstance(warm, dict) and bool(warm.get("keep_state"))
        state_out = None
        lu = None
        from . import ipm_kernels as kern

        asm = _Assembler(P, groups, Ain, N)
        all_free = len(free) == N
        # a start from an earlier iterate that has not converged in ``state_max_iter`` iterations
        # is abandoned (and retried from x by :meth:`solve`), so that a start that stalls costs
        # a bounded number of iterations
        max_iter = self.max_iter if state is None else min(self.max_iter, self.state_max_iter)
        for it in range(1, max_iter + 1):
            # residuals: r_x = P d + q + Gᵀy (G = −M_lin on blocks, Ain on rows), r_z = G d + s − h
            rx = P @ d + q
            for g, y in zip(groups, Y):
                rx -= g.adjoint(y)
            if Ain is not None:
                rx += Ain.T @ y_in
            rz = [s - g.M(d) for g, s in zip(groups, S)]
            rz_in = (Ain @ d + s_in - hin) if Ain is not None else np.zeros(0)
            gap = sum(float(np.einsum("kij,kij->", s, y)) for s, y in zip(S, Y)) + float(s_in @ y_in)
            mu = gap / deg
            pobj = 0.5 * d @ (P @ d) + q @ d
            pres = max([np.abs(r).max() for r in rz] + [np.abs(rz_in).max(initial=0.0)]) / hscale
            dres = np.abs(rx[free]).max(initial=0.0) / qscale
            rgap = gap / max(1.0, abs(pobj))
            fgap = gap / max(abs(f_ref + pobj), 1e-300)   # relative to the full objective f(x)
            history.append((pres, dres, rgap))
            if keep_state and state_out is None and rgap <= self.state_gap:
                state_out = _state_record(groups, x_ref + d, S, Y, s_in, y_in, mu, mag)
            if self.verbose:
                print(f"ipm {it:3d} pobj {pobj:+.10e} pres {pres:.1e} dres {dres:.1e} gap {rgap:.1e} fgap {fgap:.1e}")
            if pres <= self.tol and dres <= self.tol and (fgap <= self.opt_tol
                                                          or (rgap <= self.tol and fgap <= self.fgap_max)):
                status = "solved"
                break
            if it > 25 and pres > 1e3 * self.tol and pres > 0.5 * history[-11][0]:
                # the primal residual has stopped falling: most likely an infeasible round
                # (Algorithm 2's first round from rotations of the rest pose). No certificate is
                # attempted here: the caller hands the round to clarabel, which has one.
                status = "stalled (infeasible?)"
                break
            # scaling and the reduced matrix
            try:
                scal = [_nt_scaling(s, y) for s, y in zip(S, Y)]
            except np.linalg.LinAlgError:
                status = "numerical"
                break
            Kfull = asm.matrix([g.local_schur(G) for g, (Rinv, lam, G) in zip(groups, scal)],
                               (y_in / s_in) if Ain is not None else None, reg)
            Kf = Kfull if all_free else sp.csc_matrix(Kfull[free][:, free])
            try:
                if lu is None:
                    # the factor of the previous solve is reused when the pattern is the same
                    # (the rounds of one Algorithm 2 run): its ordering and symbolic analysis
                    # (a large part of one factorization's cost with METIS) are not redone
                    old = self._factor
                    lu = old.refactor(Kf) if old is not None and old.same_pattern(Kf) else BorderedFactor(Kf)
                    self._factor = lu
                else:
                    lu.refactor(Kf)
            except (RuntimeError, np.linalg.LinAlgError):
                status = "numerical"
                break
            lam_in = np.sqrt(s_in * y_in)
            dsc = np.sqrt(s_in / y_in) if len(s_in) else s_in  # W = diag(dsc)

            def direction(ds_blocks, ds_in, full=True):
                """Newton step for complementarity targets ds (scaled space); without ``full``
                the blocks' ΔS and ΔY are left out (the predictor needs the scaled ones only)."""
                rhs = -rx.copy()
                X = []
                for g, (Rinv, lam, G), ds, r in zip(groups, scal, ds_blocks, rz):
                    # X = λ ⋄ ds, W⁻¹(λ⋄ds) + (WᵀW)⁻¹ r_z
                    Xb, Ub = kern.direction_rhs(Rinv, lam, G, np.ascontiguousarray(ds), np.ascontiguousarray(r))
                    rhs += g.adjoint(Ub)
                    X.append(Xb)
                if Ain is not None:
                    Xin = ds_in / lam_in
                    rhs -= Ain.T @ (Xin / dsc + rz_in / dsc ** 2)
                dd = np.zeros(N)
                dd[free] = lu.solve(rhs[free])
                dS, dY, dSt, dYt = [], [], [], []
                for g, (Rinv, lam, G), Xb, r in zip(groups, scal, X, rz):
                    # ΔS, ΔY and the scaled W⁻ᵀΔs, WΔz
                    dSb, dYb, st, zt = kern.direction_blocks(Rinv, Xb, np.ascontiguousarray(r),
                                                             np.ascontiguousarray(g.M(dd, affine=False)), full)
                    dS.append(dSb), dY.append(dYb), dSt.append(st), dYt.append(zt)
                if Ain is not None:
                    dsi = -rz_in - Ain @ dd
                    sti = dsi / dsc
                    zti = Xin - sti
                    dyi = zti / dsc
                else:
                    dsi = sti = zti = dyi = np.zeros(0)
                return dd, dS, dY, dSt, dYt, dsi, dyi, sti, zti

            def max_alpha(dSt, dYt, sti, zti):
                a = 1.0
                for (Rinv, lam, G), st, zt in zip(scal, dSt, dYt):
                    a = _max_step(lam, st, a)
                    a = _max_step(lam, zt, a)
                if len(lam_in):
                    for v in (sti, zti):
                        neg = v < 0
                        if neg.any():
                            a = min(a, float(np.min(-lam_in[neg] / v[neg])))
                return a

            # predictor
            ds_aff = []
            for g, (Rinv, lam, G) in zip(groups, scal):
                ds = np.zeros((g.k, g.p, g.p))
                ds[:, np.arange(g.p), np.arange(g.p)] = -lam ** 2
                ds_aff.append(ds)
            ds_aff_in = -lam_in ** 2
            aff = direction(ds_aff, ds_aff_in, full=False)
            a_aff = max_alpha(aff[3], aff[4], aff[7], aff[8])
            # correctors where a solve costs little beside a factorization (Gondzio's rule, on
            # the factor's mean column count: a factorization costs about that many solves)
            n_try = self.correctors if lu.spd.nnz >= self.corr_fill * len(free) else 0
            if n_try and self.aff_quantile > 0.0:
                # σ from a quantile of the blocks' own affine steps, not their minimum: a tail
                # of badly centred blocks would otherwise hold μ's decrease back for all
                # (from every ``stride``-th block: a quantile needs no more than 2¹⁴ samples)
                per = []
                for g, (_, lb, _), st, zt in zip(groups, scal, aff[3], aff[4]):
                    pick = slice(None, None, max(1, g.k >> 14))
                    lam_s = np.ascontiguousarray(lb[pick])
                    per.append(np.minimum(kern.block_steps(lam_s, np.ascontiguousarray(st[pick]), _pairs(g.p)),
                                          kern.block_steps(lam_s, np.ascontiguousarray(zt[pick]), _pairs(g.p))))
                a_aff = max(a_aff, float(np.quantile(np.concatenate(per), self.aff_quantile)))
            sigma = float(np.clip((1.0 - a_aff) ** 3, 0.0, 1.0))
            # corrector: −λ∘λ − (W⁻ᵀΔs_a)∘(WΔz_a) + σμe
            ds_c = [kern.corrector_target(lam, st, zt, sigma * mu)
                    for (Rinv, lam, G), st, zt in zip(scal, aff[3], aff[4])]
            ds_c_in = -lam_in ** 2 - aff[7] * aff[8] + sigma * mu
            dd, dS, dY, dSt, dYt, dsi, dyi, sti, zti = direction(ds_c, ds_c_in)
            a_max = max_alpha(dSt, dYt, sti, zti)
            lo, hi = self.beta[0] * sigma * mu, self.beta[1] * sigma * mu
            for _ in range(n_try):
                # Gondzio's centrality correctors: the few blocks that stop the step short
                # are pushed back toward the central path, on the same factor
                if a_max >= 1.0:
                    break
                a_try = min(1.0, a_max + self.aspire)
                corr = [kern.centrality_correction(lb, st, zt, a_try, lo, hi, _pairs(g.p))
                        for g, (_, lb, _), st, zt in zip(groups, scal, dSt, dYt)]
                c_in = np.zeros(0)
                if Ain is not None:     # the linear rows: the same rule on scalars
                    v = (lam_in + a_try * sti) * (lam_in + a_try * zti)
                    c_in = np.where(v < lo, lo - v, np.where(v > hi, np.maximum(hi - v, -hi), 0.0))
                if not any(c.any() for c in corr) and not c_in.any():
                    break
                ds_try = [a + b for a, b in zip(ds_c, corr)]
                ds_try_in = ds_c_in + c_in if len(c_in) else ds_c_in
                cand = direction(ds_try, ds_try_in)
                a_new = max_alpha(cand[3], cand[4], cand[7], cand[8])
                if a_new < a_max + self.gain * (a_try - a_max):
                    break
                ds_c, ds_c_in, a_max = ds_try, ds_try_in, a_new
                dd, dS, dY, dSt, dYt, dsi, dyi, sti, zti = cand
                n_corr += 1
            alpha = min(1.0, self.step * a_max)
            if self.verbose:
                print(f"    a_aff {a_aff:.3f} sigma {sigma:.3e} alpha {alpha:.3f} mu {mu:.2e}")
            d = d + alpha * dd
            # in place: ΔS, ΔY are exactly symmetric (written so by the kernels), and so are S, Y
            for s, ds, y, dy in zip(S, dS, Y, dY):
                ds *= alpha
                s += ds
                dy *= alpha
                y += dy
            if Ain is not None:
                s_in = s_in + alpha * dsi
                y_in = y_in + alpha * dyi
        x = x_ref + d
        t1 = time.perf_counter()
        if status != "solved":
            last = history[-1] if history else (np.inf,) * 3
            raise SolverError(f"ipm did not solve the step problem: {status} after {it} iterations "
                              f"(primal {last[0]:.1e}, dual {last[1]:.1e}, gap {last[2]:.1e}; "
                              f"{problem.m} blocks, {N} unknowns); use clarabel")
        r = problem.residuals(x)  # measured from x: the certificate
        worst = max(r["eq"], r["ineq"], r["upper"], r["lower"])
        has_lower = problem.lower is not None and len(problem.lower.idx) > 0
        certified = bool(worst <= 1e-9 and (not has_lower or r["min_det"] > 0))
        return StepResult(x=x, objective=problem.objective(x), status="solved", backend=self.name,
                          build_s=0.0, solve_s=t1 - t0, iterations=it,
                          info={"worst_violation": worst, "min_det": r["min_det"], "certified": certified,
                                "warm": {"x": x.copy(), "R": lower_rotations(problem)}, "residuals": history[-1],
                                "correctors": n_corr, "state": state_out, "state_start": state is not None,
                                "factor": lu.spd.backend if lu is not None else None})
