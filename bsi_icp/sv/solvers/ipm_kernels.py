"""Compiled per-block kernels of the structured interior point method (:mod:`.ipm`).

Each function loops over blocks in parallel (numba ``prange``), on small dense p×p matrices
(p = 6 for the upper LMI, 3 for the lower), with one LAPACK call per block where one is needed
and no Python per block. Shapes: k blocks, p×p matrices, nz local coordinates of a block.
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange


@njit(cache=True, inline="always")
def _chol(A, L):
    """Lower Cholesky factor of the small SPD ``A`` into ``L``; False if A is not PD."""
    p = A.shape[0]
    for j in range(p):
        s = A[j, j]
        for t in range(j):
            s -= L[j, t] * L[j, t]
        if not s > 0.0:
            return False
        d = np.sqrt(s)
        L[j, j] = d
        for i in range(j + 1, p):
            s = A[i, j]
            for t in range(j):
                s -= L[i, t] * L[j, t]
            L[i, j] = s / d
        for i in range(j):
            L[i, j] = 0.0
    return True


@njit(cache=True, inline="always")
def _tri_inv(L, Li):
    """Inverse of the lower-triangular ``L`` into ``Li``."""
    p = L.shape[0]
    for j in range(p):
        for i in range(p):
            Li[i, j] = 0.0
        Li[j, j] = 1.0 / L[j, j]
        for i in range(j + 1, p):
            s = 0.0
            for t in range(j, i):
                s -= L[i, t] * Li[t, j]
            Li[i, j] = s / L[i, i]


@njit(cache=True, inline="always")
def _jacobi(A, V, w, sweeps=30, abs_off=0.0, vectors=True):
    """Eigen-decomposition of the small symmetric ``A`` (destroyed) by cyclic Jacobi:
    eigenvalues into ``w``, eigenvectors into the columns of ``V`` (if ``vectors``). No LAPACK,
    no allocation. Stops when the squared off-diagonal sum (upper triangle) falls to 1e-30 of
    the diagonal's or to ``abs_off``, and returns that sum as last measured: an upper bound of
    the final one (every rotation lowers it), so λ(A) lie within sqrt(2·off) of ``w``."""
    p = A.shape[0]
    if vectors:
        for i in range(p):
            for j in range(p):
                V[i, j] = 1.0 if i == j else 0.0
    off = 0.0
    for _ in range(sweeps):
        off = 0.0
        diag = 0.0
        for i in range(p):
            diag += A[i, i] * A[i, i]
            for j in range(i + 1, p):
                off += A[i, j] * A[i, j]
        if off <= 1e-30 * diag or off <= abs_off:
            break
        for i in range(p - 1):
            for j in range(i + 1, p):
                aij = A[i, j]
                if aij == 0.0:
                    continue
                theta = (A[j, j] - A[i, i]) / (2.0 * aij)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                sn = t * c
                for r in range(p):
                    ari, arj = A[r, i], A[r, j]
                    A[r, i] = c * ari - sn * arj
                    A[r, j] = sn * ari + c * arj
                for r in range(p):
                    air, ajr = A[i, r], A[j, r]
                    A[i, r] = c * air - sn * ajr
                    A[j, r] = sn * air + c * ajr
                if vectors:
                    for r in range(p):
                        vri, vrj = V[r, i], V[r, j]
                        V[r, i] = c * vri - sn * vrj
                        V[r, j] = sn * vri + c * vrj
    for i in range(p):
        w[i] = A[i, i]
    return off


@njit(parallel=True, cache=True)
def nt_scaling(S, Y):
    """NT scaling of PD blocks ``S, Y (k, p, p)``: (Rinv (k, p, p), lam (k, p), ok (k,)) with
    Rᵀ Y R = R⁻¹ S R⁻ᵀ = diag(lam), R = L_s V Λ^{-1/2} from the SVD L_yᵀ L_s = U Λ Vᵀ
    (CVXOPT's construction). ok[i] is False where S_i or Y_i is not PD."""
    k, p, _ = S.shape
    Rinv = np.zeros((k, p, p))
    lam = np.ones((k, p))
    ok = np.ones(k, dtype=np.bool_)
    for i in prange(k):
        Ls = np.zeros((p, p))
        Ly = np.zeros((p, p))
        if not (_chol(S[i], Ls) and _chol(Y[i], Ly)):
            ok[i] = False
            continue
        M = np.zeros((p, p))
        for a in range(p):
            for b in range(p):
                acc = 0.0
                for t in range(max(a, b), p):
                    acc += Ly[t, a] * Ls[t, b]
                M[a, b] = acc
        # M = U Λ Vᵀ: V and Λ² from the eigen-decomposition of MᵀM (on the central path Λ
        # is well conditioned, Λ² ≈ μ I, so squaring loses nothing that matters here)
        MtM = np.zeros((p, p))
        for a in range(p):
            for b in range(p):
                acc = 0.0
                for t in range(p):
                    acc += M[t, a] * M[t, b]
                MtM[a, b] = acc
        V = np.zeros((p, p))
        w2 = np.zeros(p)
        _jacobi(MtM, V, w2)
        bad = False
        for a in range(p):
            if not w2[a] > 0.0:
                bad = True
        if bad:
            ok[i] = False
            continue
        Vt = V.T
        sv = np.sqrt(w2)
        Li = np.zeros((p, p))
        _tri_inv(Ls, Li)
        for a in range(p):
            r = np.sqrt(sv[a])
            lam[i, a] = sv[a]
            for b in range(p):
                acc = 0.0
                for t in range(b, p):
                    acc += Vt[a, t] * Li[t, b]
                Rinv[i, a, b] = r * acc
    return Rinv, lam, ok


@njit(parallel=True, cache=True)
def gram(Rinv):
    """G = Rinvᵀ Rinv per block (the inverse NT scaling matrix W_nt⁻¹)."""
    k, p, _ = Rinv.shape
    G = np.empty((k, p, p))
    for i in prange(k):
        for a in range(p):
            for b in range(a, p):
                acc = 0.0
                for t in range(p):
                    acc += Rinv[i, t, a] * Rinv[i, t, b]
                G[i, a, b] = acc
                G[i, b, a] = acc
    return G


@njit(parallel=True, cache=True)
def min_scaled_eig(lam, D, alpha):
    """A lower bound on min over blocks of λmin(E_i), E_i = diag(lam)^{-1/2} sym(D_i)
    diag(lam)^{-1/2}, over the blocks that limit a step ``alpha`` (diag(lam) + α D_i not PD);
    −0.5/alpha where none does. Blocks are screened by one Cholesky of I + α E_i; the others
    get a cyclic Jacobi stopped once its off-diagonal part F has ‖F‖_F ≤ 1e-4 and return
    min(diag) − ‖F‖_F, which is ≤ λmin by Weyl's inequality: the step taken from it is never
    longer than the true one, and at most 1e-4 (relative to λmin ≤ −1/α) shorter."""
    k, p, _ = D.shape
    out = np.empty(k)
    for i in prange(k):
        E = np.empty((p, p))
        V = np.empty((p, p))
        for a in range(p):
            for b in range(p):
                E[a, b] = 0.5 * (D[i, a, b] + D[i, b, a]) / np.sqrt(lam[i, a] * lam[i, b])
        for a in range(p):
            V[a, a] = alpha * E[a, a] + 1.0 + 1e-12
            for b in range(a + 1, p):
                V[a, b] = alpha * E[a, b]
                V[b, a] = alpha * E[a, b]
        L = np.zeros((p, p))
        if _chol(V, L):
            out[i] = -0.5 / alpha
            continue
        w = np.empty(p)
        off = _jacobi(E, V, w, 30, 0.5e-8, False)
        m = w.min()
        out[i] = m - np.sqrt(2.0 * off)
    return out.min() if k else -0.5 / alpha


@njit(parallel=True, cache=True)
def local_schur(rows, cols, vals, shared, G, ecol, evals, nl):
    """Eᵢᵀ Hᵢ Eᵢ per block (k, nl, nl): the block's contribution to the reduced Newton matrix
    over its nl local unknowns, with (Hᵢ)_ab = tr(C_a G C_b G) = Σ C_a[r,c] C_b[u,v] G[c,u]
    G[v,r] (G = W_nt⁻¹, (k, p, p)). Eᵢ (its rows of Z over the local unknowns) is given by
    the nonzeros of each row, ``ecol, evals (k, nz, w)`` (zero-padded): a Jacobian entry depends
    on few vertex coordinates (2 to 4), so Hᵢ Eᵢ and Eᵢᵀ(HᵢEᵢ) cost nz²·w and nz·w·nl instead
    of nz²·nl and nz·nl².

    C_a is given by its nonzeros: ``rows, cols (nz, t)`` (−1 pads) and ``vals (1 or k, nz, t)``.
    """
    k, p, _ = G.shape
    nz, t = rows.shape
    w = ecol.shape[2]
    out = np.zeros((k, nl, nl))
    stride = 0 if shared else 1
    for i in prange(k):
        ci = i * stride
        H = np.empty((nz, nz))
        for a in range(nz):
            for b in range(a, nz):
                s = 0.0
                for e in range(t):
                    r1 = rows[a, e]
                    if r1 < 0:
                        break
                    c1 = cols[a, e]
                    v1 = vals[ci, a, e]
                    for f in range(t):
                        r2 = rows[b, f]
                        if r2 < 0:
                            break
                        s += v1 * vals[ci, b, f] * G[i, c1, r2] * G[i, cols[b, f], r1]
                H[a, b] = s
                H[b, a] = s
        HE = np.zeros((nz, nl))      # H E: column b of H times row b of E
        for b in range(nz):
            for j in range(w):
                v = evals[i, b, j]
                if v == 0.0:
                    continue
                c = ecol[i, b, j]
                for a in range(nz):
                    HE[a, c] += H[a, b] * v
        for a in range(nz):          # Eᵀ (H E): row a of E times row a of H E
            for j in range(w):
                v = evals[i, a, j]
                if v == 0.0:
                    continue
                c = ecol[i, a, j]
                for d in range(nl):
                    out[i, c, d] += v * HE[a, d]
    return out


@njit(parallel=True, cache=True)
def direction_rhs(Rinv, lam, G, ds, r):
    """The block part of the Newton right-hand side, fused: X = λ ⋄ ds (X_ab = 2 ds_ab /
    (λ_a + λ_b)) and U = Rinvᵀ X Rinv + Gᵀ r G (= W⁻¹(λ⋄ds) + (WᵀW)⁻¹ r_z), each (k, p, p)."""
    k, p, _ = Rinv.shape
    X = np.empty((k, p, p))
    U = np.empty((k, p, p))
    for i in prange(k):
        T = np.empty((p, p))
        T2 = np.empty((p, p))
        for a in range(p):
            for b in range(p):
                X[i, a, b] = 2.0 * ds[i, a, b] / (lam[i, a] + lam[i, b])
        for a in range(p):          # T = Rinvᵀ X,  T2 = Gᵀ r
            for b in range(p):
                acc = 0.0
                acc2 = 0.0
                for t in range(p):
                    acc += Rinv[i, t, a] * X[i, t, b]
                    acc2 += G[i, t, a] * r[i, t, b]
                T[a, b] = acc
                T2[a, b] = acc2
        for a in range(p):
            for b in range(p):
                acc = 0.0
                for t in range(p):
                    acc += T[a, t] * Rinv[i, t, b] + T2[a, t] * G[i, t, b]
                U[i, a, b] = acc
    return X, U


@njit(cache=True, inline="always")
def _sym_times(T, B, transpose, out):
    """out = sym(T Bᵀ) if ``transpose`` else sym(T B), for p×p matrices (symmetric up to
    rounding in exact arithmetic: the symmetrization removes the rounding)."""
    p = T.shape[0]
    for a in range(p):
        for b in range(a, p):
            acc = 0.0
            acc2 = 0.0
            for t in range(p):
                if transpose:
                    acc += T[a, t] * B[b, t]
                    acc2 += T[b, t] * B[a, t]
                else:
                    acc += T[a, t] * B[t, b]
                    acc2 += T[b, t] * B[t, a]
            v = 0.5 * (acc + acc2)
            out[a, b] = v
            out[b, a] = v


@njit(parallel=True, cache=True)
def direction_blocks(Rinv, X, r, Mdd):
    """The block part of a Newton step from Δx, fused: ΔS = sym(−r + M_lin(Δx)), the scaled
    s̃ = sym(Rinv ΔS Rinvᵀ) (W⁻ᵀΔs), z̃ = X − s̃ (WΔz) and ΔY = sym(Rinvᵀ z̃ Rinv) (k, p, p)."""
    k, p, _ = Rinv.shape
    dS = np.empty((k, p, p))
    dY = np.empty((k, p, p))
    st = np.empty((k, p, p))
    zt = np.empty((k, p, p))
    for i in prange(k):
        T = np.empty((p, p))
        for a in range(p):
            for b in range(a, p):
                v = -0.5 * (r[i, a, b] + r[i, b, a]) + 0.5 * (Mdd[i, a, b] + Mdd[i, b, a])
                dS[i, a, b] = v
                dS[i, b, a] = v
        for a in range(p):          # T = Rinv ΔS
            for b in range(p):
                acc = 0.0
                for t in range(p):
                    acc += Rinv[i, a, t] * dS[i, t, b]
                T[a, b] = acc
        _sym_times(T, Rinv[i], True, st[i])      # s̃ = sym(T Rinvᵀ)
        for a in range(p):
            for b in range(p):
                zt[i, a, b] = X[i, a, b] - st[i, a, b]
        for a in range(p):          # T = Rinvᵀ z̃
            for b in range(p):
                acc = 0.0
                for t in range(p):
                    acc += Rinv[i, t, a] * zt[i, t, b]
                T[a, b] = acc
        _sym_times(T, Rinv[i], False, dY[i])     # ΔY = sym(T Rinv)
    return dS, dY, st, zt


@njit(parallel=True, cache=True)
def block_matrices(rows, ccols, vals, shared, ecol, evals, cols, z0, x, affine, p):
    """M_i = Σ_a C_ia z_ia per block (k, p, p), z_i = E_i x[cols_i] (+ z0_i if ``affine``):
    the blocks' matrices at x from their local rows of Z (the nonzeros ``ecol, evals (k, nz,
    w)`` of E_i over the local unknowns ``cols (k, nl)``) and the nonzeros of the coefficient
    matrices (as in :func:`local_schur`)."""
    k, nz, w = ecol.shape
    t = rows.shape[1]
    stride = 0 if shared else 1
    out = np.zeros((k, p, p))
    for i in prange(k):
        ci = i * stride
        for a in range(nz):
            za = z0[i, a] if affine else 0.0
            for j in range(w):
                za += evals[i, a, j] * x[cols[i, ecol[i, a, j]]]
            if za == 0.0:
                continue
            for e in range(t):
                r = rows[a, e]
                if r < 0:
                    break
                out[i, r, ccols[a, e]] += vals[ci, a, e] * za
    return out


@njit(parallel=True, cache=True)
def block_adjoint(rows, ccols, vals, shared, ecol, evals, nl, U):
    """Local adjoint w_i = E_iᵀ [tr(C_ia U_i)]_a (k, nl) of block matrices ``U (k, p, p)``;
    the x-space image is the scatter-add of w over the blocks' columns."""
    k, nz, w = ecol.shape
    t = rows.shape[1]
    stride = 0 if shared else 1
    out = np.zeros((k, nl))
    for i in prange(k):
        ci = i * stride
        for a in range(nz):
            ta = 0.0
            for e in range(t):
                r = rows[a, e]
                if r < 0:
                    break
                ta += vals[ci, a, e] * U[i, r, ccols[a, e]]
            if ta == 0.0:
                continue
            for j in range(w):
                out[i, ecol[i, a, j]] += evals[i, a, j] * ta
    return out


@njit(parallel=True, cache=True)
def corrector_target(lam, st, zt, smu):
    """Mehrotra's complementarity target per block: −diag(λ)² − sym(s̃ z̃) + σμ I (k, p, p),
    with s̃, z̃ the (symmetric) scaled affine directions."""
    k, p, _ = st.shape
    out = np.empty((k, p, p))
    for i in prange(k):
        _sym_times(st[i], zt[i], False, out[i])
        for a in range(p):
            for b in range(p):
                out[i, a, b] = -out[i, a, b]
            out[i, a, a] += smu - lam[i, a] * lam[i, a]
    return out


@njit(cache=True, inline="always")
def _block_columns(indptr, indices, i, nz):
    """The sorted distinct column indices of rows i·nz … (i+1)·nz − 1 of a CSR matrix."""
    buf = np.sort(indices[indptr[i * nz]:indptr[(i + 1) * nz]])
    n = 0
    for j in range(len(buf)):
        if j == 0 or buf[j] != buf[j - 1]:
            buf[n] = buf[j]
            n += 1
    return buf[:n]


@njit(cache=True)
def local_columns(indptr, indices, data, nz, k):
    """The distinct columns of each block's nz rows of a canonical CSR matrix (sorted indices,
    no column twice in a row), padded with the block's first column, and the block's rows over
    them by their nonzeros: (cols (k, nl), ecol (k, nz, w), evals (k, nz, w)); row a of block i
    is Σ_j evals[i, a, j] e_{ecol[i, a, j]} over the local unknowns (zero-padded, w the most
    nonzeros of a row)."""
    counts = np.zeros(k, dtype=np.int64)
    w = 1
    for i in range(k):
        counts[i] = len(_block_columns(indptr, indices, i, nz))
        for a in range(nz):
            r = i * nz + a
            w = max(w, indptr[r + 1] - indptr[r])
    nl = counts.max() if k else 0
    cols = np.zeros((k, nl), dtype=np.int64)
    ecol = np.zeros((k, nz, w), dtype=np.int64)
    evals = np.zeros((k, nz, w))
    for i in range(k):
        u = _block_columns(indptr, indices, i, nz)
        n = len(u)
        cols[i, :n] = u
        cols[i, n:] = u[0] if n else 0
        for a in range(nz):
            r = i * nz + a
            for j, q in enumerate(range(indptr[r], indptr[r + 1])):
                ecol[i, a, j] = np.searchsorted(u, indices[q])
                evals[i, a, j] = data[q]
    return cols, ecol, evals


@njit(parallel=True, cache=True)
def csc_positions(indptr, indices, rows, cols):
    """Position in a CSC pattern (sorted row indices per column) of every (rows[j], cols[j])."""
    n = rows.shape[0]
    out = np.empty(n, dtype=np.int64)
    for j in prange(n):
        c = cols[j]
        lo, hi = indptr[c], indptr[c + 1]
        r = rows[j]
        while lo < hi:
            mid = (lo + hi) // 2
            if indices[mid] < r:
                lo = mid + 1
            else:
                hi = mid
        out[j] = lo
    return out


@njit(cache=True)
def scatter_add(data, pos, vals):
    """data[pos[j]] += vals[j] for every j with pos[j] ≥ 0 (serial: positions repeat)."""
    for j in range(pos.shape[0]):
        q = pos[j]
        if q >= 0:
            data[q] += vals[j]
