"""Compiled per-block kernels of the structured interior point method (:mod:`.ipm`).

Each function loops over blocks in parallel (numba ``prange``, in chunks of ``CHUNK`` blocks
where a block needs scratch matrices), on small dense p×p matrices (p = 6 for the upper LMI, 3
for the lower, each compiled with p constant; see the note at ``CHUNK``), with no LAPACK call
and no Python per block (Cholesky, triangular inverse and Jacobi eigen-decomposition are written
out). Shapes: k blocks, p×p matrices, nz local coordinates of a block.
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


def round_robin(p: int) -> np.ndarray:
    """A parallel ordering of the p(p−1)/2 Jacobi pairs (the round-robin tournament, with a
    bye where p is odd): (rounds, p // 2, 2) int64, each round p // 2 disjoint pairs (i < j),
    every pair in exactly one round."""
    q = p + (p % 2)
    idx = list(range(q))
    out = np.zeros((max(q - 1, 1), p // 2, 2), dtype=np.int64)
    for r in range(q - 1):
        pairs = sorted(tuple(sorted((idx[m], idx[q - 1 - m]))) for m in range(q // 2))
        out[r] = np.array([pr for pr in pairs if pr[1] < p], dtype=np.int64).reshape(-1, 2)
        idx = [idx[0], idx[-1]] + idx[1:-1]
    return out


@njit(cache=True, inline="always")
def _jacobi(A, V, w, pairs, sweeps=30, abs_off=0.0, vectors=True):
    """Eigen-decomposition of the small symmetric ``A`` (destroyed) by Jacobi rotations in the
    parallel (round-robin) ordering ``pairs`` (:func:`round_robin`): eigenvalues into ``w``,
    eigenvectors into the columns of ``V`` (if ``vectors``). The rotations of one round act on
    disjoint pairs of rows and columns, so they commute: their angles are computed together
    and applied in one pass over the rows and one over the columns, which keeps several
    independent square roots and divisions in flight (the cyclic ordering chains every
    rotation on the previous one; faster on the 6×6 NT scalings, same eigenvalues to 1e-15). No
    LAPACK, no allocation beyond two small arrays. Stops when the squared off-diagonal sum
    (upper triangle) falls to 1e-30 of the diagonal's or to ``abs_off``, and returns that sum
    as last measured: an upper bound of the final one (every rotation lowers it), so λ(A)
    lie within sqrt(2·off) of ``w``."""
    p = A.shape[0]
    nr, npr, _ = pairs.shape
    c = np.empty(npr)
    s = np.empty(npr)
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
        for rnd in range(nr):
            for m in range(npr):
                i, j = pairs[rnd, m, 0], pairs[rnd, m, 1]
                aij = A[i, j]
                rot = aij != 0.0
                theta = (A[j, j] - A[i, i]) / (2.0 * aij if rot else 1.0)
                t = (1.0 if theta >= 0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                t = t if rot else 0.0
                cm = 1.0 / np.sqrt(t * t + 1.0)
                c[m] = cm
                s[m] = t * cm
            for r in range(p):          # A ← A J (columns i, j of every pair)
                for m in range(npr):
                    i, j = pairs[rnd, m, 0], pairs[rnd, m, 1]
                    ari, arj = A[r, i], A[r, j]
                    A[r, i] = c[m] * ari - s[m] * arj
                    A[r, j] = s[m] * ari + c[m] * arj
            for m in range(npr):        # A ← Jᵀ A (rows i, j)
                i, j = pairs[rnd, m, 0], pairs[rnd, m, 1]
                for r in range(p):
                    air, ajr = A[i, r], A[j, r]
                    A[i, r] = c[m] * air - s[m] * ajr
                    A[j, r] = s[m] * air + c[m] * ajr
            if vectors:
                for r in range(p):
                    for m in range(npr):
                        i, j = pairs[rnd, m, 0], pairs[rnd, m, 1]
                        vri, vrj = V[r, i], V[r, j]
                        V[r, i] = c[m] * vri - s[m] * vrj
                        V[r, j] = s[m] * vri + c[m] * vrj
    for i in range(p):
        w[i] = A[i, i]
    return off


_RR3 = round_robin(3)
_RR6 = round_robin(6)
CHUNK = 64  # blocks per scratch allocation in the kernels that need scratch matrices
# Kernels on p×p blocks dispatch on p (``if p == 6: _body(..., 6) elif p == 3: _body(..., 3)
# else: _body(..., p)``) to bodies inlined at the numba IR level, so that a literal p reaches the
# compiler as a constant and the small loops are unrolled; the dispatch is written out in each
# kernel because only a literal at the call site is folded.


@njit(cache=True, inline="always")
def _nt_scaling(S, Y, Rinv, lam, G, ok, p, pairs):
    k = S.shape[0]
    for ch in prange((k + CHUNK - 1) // CHUNK):
        scratch = np.zeros((5, p, p))   # L_s, L_y, M, V, L_s⁻¹ of one block
        Ls, Ly, M, V, Li = scratch[0], scratch[1], scratch[2], scratch[3], scratch[4]
        w2 = np.zeros(p)
        for i in range(ch * CHUNK, min(k, ch * CHUNK + CHUNK)):
            if not (_chol(S[i], Ls) and _chol(Y[i], Ly)):
                ok[i] = False
                continue
            # M = L_yᵀ L_s = U Λ Vᵀ: V and Λ² from the eigen-decomposition of MᵀM (on the
            # central path Λ is well conditioned, Λ² ≈ μ I, so squaring loses nothing here)
            for a in range(p):
                for b in range(p):
                    acc = 0.0
                    for t in range(max(a, b), p):
                        acc += Ly[t, a] * Ls[t, b]
                    M[a, b] = acc
            for a in range(p):        # MᵀM into Li (a scratch here)
                for b in range(a, p):
                    acc = 0.0
                    for t in range(p):
                        acc += M[t, a] * M[t, b]
                    Li[a, b] = acc
                    Li[b, a] = acc
            _jacobi(Li, V, w2, pairs)
            bad = False
            for a in range(p):
                if not w2[a] > 0.0:
                    bad = True
            if bad:
                ok[i] = False
                continue
            _tri_inv(Ls, Li)
            for a in range(p):        # Rinv = R⁻¹ = Λ^{1/2} Vᵀ L_s⁻¹
                sv = np.sqrt(w2[a])
                r = np.sqrt(sv)
                lam[i, a] = sv
                for b in range(p):
                    acc = 0.0
                    for t in range(b, p):
                        acc += V[t, a] * Li[t, b]
                    Rinv[i, a, b] = r * acc
            for a in range(p):        # G = Rinvᵀ Rinv
                for b in range(a, p):
                    acc = 0.0
                    for t in range(p):
                        acc += Rinv[i, t, a] * Rinv[i, t, b]
                    G[i, a, b] = acc
                    G[i, b, a] = acc


@njit(parallel=True, cache=True)
def nt_scaling(S, Y, pairs):
    """NT scaling of PD blocks ``S, Y (k, p, p)``: (Rinv (k, p, p), lam (k, p), G (k, p, p),
    ok (k,)) with Rᵀ Y R = R⁻¹ S R⁻ᵀ = diag(lam), R = L_s V Λ^{-1/2} from the SVD
    L_yᵀ L_s = U Λ Vᵀ (CVXOPT's construction), and G = Rinvᵀ Rinv = W_nt⁻¹. ok[i] is False
    where S_i or Y_i is not PD. ``pairs``: the Jacobi ordering (:func:`round_robin`) for sizes
    other than 3 and 6, which are compiled with their size and ordering as constants (the
    loops unrolled, faster than with both given at run time)."""
    k, p, _ = S.shape
    Rinv = np.zeros((k, p, p))
    lam = np.ones((k, p))
    G = np.zeros((k, p, p))
    ok = np.ones(k, dtype=np.bool_)
    if p == 6:
        _nt_scaling(S, Y, Rinv, lam, G, ok, 6, _RR6)
    elif p == 3:
        _nt_scaling(S, Y, Rinv, lam, G, ok, 3, _RR3)
    else:
        _nt_scaling(S, Y, Rinv, lam, G, ok, p, pairs)
    return Rinv, lam, G, ok


@njit(cache=True, inline="always")
def _scaled_block(lam, D, i, E, p):
    """E = diag(λ_i)^{-1/2} sym(D_i) diag(λ_i)^{-1/2}: the step-length matrix of block i
    (diag(λ_i) + α D_i ⪰ 0 ⇔ I + α E ⪰ 0)."""
    for a in range(p):
        for b in range(p):
            E[a, b] = 0.5 * (D[i, a, b] + D[i, b, a]) / np.sqrt(lam[i, a] * lam[i, b])


@njit(cache=True, inline="always")
def _min_scaled_eig(lam, D, alpha, out, chunk, p, pairs):
    k = D.shape[0]
    for ch in prange(out.shape[0]):
        E = np.empty((p, p))
        V = np.empty((p, p))
        L = np.zeros((p, p))
        w = np.empty(p)
        a_run = alpha
        for i in range(ch * chunk, min(k, ch * chunk + chunk)):
            _scaled_block(lam, D, i, E, p)
            for a in range(p):
                V[a, a] = a_run * E[a, a] + 1.0 + 1e-12
                for b in range(a + 1, p):
                    V[a, b] = a_run * E[a, b]
                    V[b, a] = a_run * E[a, b]
            if _chol(V, L):
                continue
            off = _jacobi(E, V, w, pairs, 30, 0.5e-8, False)
            m = w.min() - np.sqrt(2.0 * off)
            if m < out[ch]:
                out[ch] = m
            if m < -1.0 / a_run:
                a_run = -1.0 / m


@njit(parallel=True, cache=True)
def min_scaled_eig(lam, D, alpha, pairs, chunk=256):
    """A lower bound on min over blocks of λmin(E_i), E_i = diag(lam)^{-1/2} sym(D_i)
    diag(lam)^{-1/2}, over the blocks that limit a step ``alpha`` (diag(lam) + α D_i not PD);
    −0.5/alpha where none does. Blocks are screened by one Cholesky of I + a E_i, a the
    running step of their chunk of ``chunk`` blocks (α shortened by every limiting block the
    chunk has met: a block that does not limit it cannot lower the minimum); the others get a
    Jacobi decomposition (ordering ``pairs`` for sizes other than 3 and 6, see
    :func:`nt_scaling`) stopped once its off-diagonal part F has ‖F‖_F ≤ 1e-4, and return
    min(diag) − ‖F‖_F, which is ≤ λmin by Weyl's inequality: the step taken from it is never
    longer than the true one, and at most 1e-4 (relative to λmin ≤ −1/α) shorter."""
    k, p, _ = D.shape
    out = np.full(max((k + chunk - 1) // chunk, 1), -0.5 / alpha)
    if k == 0:
        return out[0]
    if p == 6:
        _min_scaled_eig(lam, D, alpha, out, chunk, 6, _RR6)
    elif p == 3:
        _min_scaled_eig(lam, D, alpha, out, chunk, 3, _RR3)
    else:
        _min_scaled_eig(lam, D, alpha, out, chunk, p, pairs)
    return out.min()


@njit(cache=True, inline="always")
def _local_schur(rows, cols, vals, G, ecol, evals, nl, out, p):
    k = G.shape[0]
    stride = 0 if vals.shape[0] == 1 else 1   # one shared C, or one per block (k = 1: the same)
    nz, t = rows.shape
    w = ecol.shape[2]
    for ch in prange((k + CHUNK - 1) // CHUNK):
        H = np.empty((nz, nz))
        HE = np.empty((nz, nl))
        T = np.empty((p, p))
        for i in range(ch * CHUNK, min(k, ch * CHUNK + CHUNK)):
            ci = i * stride
            for a in range(nz):
                # T = G C_a G: Σ over C_a's nonzeros (r, c, v) of v · G[:, r] ⊗ G[c, :]
                for u in range(p):
                    for x in range(p):
                        T[u, x] = 0.0
                for e in range(t):
                    r = rows[a, e]
                    if r < 0:
                        break
                    c = cols[a, e]
                    v = vals[ci, a, e]
                    for u in range(p):
                        gu = v * G[i, u, r]
                        for x in range(p):
                            T[u, x] += gu * G[i, c, x]
                for b in range(a, nz):      # H_ab = tr(C_b T) = Σ_f v_f T[c_f, r_f]
                    s = 0.0
                    for f in range(t):
                        r = rows[b, f]
                        if r < 0:
                            break
                        s += vals[ci, b, f] * T[cols[b, f], r]
                    H[a, b] = s
                    H[b, a] = s
            for a in range(nz):             # H E: column b of H times row b of E
                for c in range(nl):
                    HE[a, c] = 0.0
            for b in range(nz):
                for j in range(w):
                    v = evals[i, b, j]
                    if v == 0.0:
                        continue
                    c = ecol[i, b, j]
                    for a in range(nz):
                        HE[a, c] += H[a, b] * v
            for a in range(nz):             # Eᵀ (H E): row a of E times row a of H E
                for j in range(w):
                    v = evals[i, a, j]
                    if v == 0.0:
                        continue
                    c = ecol[i, a, j]
                    o = c * (c + 1) // 2
                    for d in range(c + 1):
                        out[i, o + d] += v * HE[a, d]


@njit(parallel=True, cache=True)
def local_schur(rows, cols, vals, shared, G, ecol, evals, nl):
    """The lower triangle of Eᵢᵀ Hᵢ Eᵢ per block, packed by rows (k, nl(nl+1)/2; entry (c, d),
    d ≤ c, at c(c+1)/2 + d): the block's contribution to the reduced Newton matrix over its nl
    local unknowns (symmetric: the assembly adds each pair once, at its lower position), with
    (Hᵢ)_ab = tr(C_b T_a), T_a = G C_a G (G = W_nt⁻¹, (k, p, p)): t·p² + nz·t per coordinate a
    for the t nonzeros of C_a, against t²·nz for the sum Σ C_a[r,c] C_b[u,v] G[c,u] G[v,r]
    over both matrices' nonzeros (the lower LMI's C_a have up to 6). Eᵢ (its rows of Z over the
    local unknowns) is given by the nonzeros of each row, ``ecol, evals (k, nz, w)``
    (zero-padded): a Jacobian entry depends on few vertex coordinates (2 to 4), so Hᵢ Eᵢ and
    Eᵢᵀ(HᵢEᵢ) cost nz²·w and nz·w·nl instead of nz²·nl and nz·nl². Sizes 3 and 6 are compiled
    with p constant (as in :func:`nt_scaling`).

    C_a is given by its nonzeros: ``rows, cols (nz, t)`` (−1 pads) and ``vals (1 or k, nz, t)``.
    """
    k, p, _ = G.shape
    out = np.zeros((k, nl * (nl + 1) // 2))
    if p == 6:
        _local_schur(rows, cols, vals, G, ecol, evals, nl, out, 6)
    elif p == 3:
        _local_schur(rows, cols, vals, G, ecol, evals, nl, out, 3)
    else:
        _local_schur(rows, cols, vals, G, ecol, evals, nl, out, p)
    return out


@njit(cache=True, inline="always")
def _direction_rhs(Rinv, lam, G, ds, r, X, U, p):
    k = Rinv.shape[0]
    for ch in prange((k + CHUNK - 1) // CHUNK):
        TT = np.empty((2, p, p))   # scratch: T = Rinvᵀ X and T2 = Gᵀ r of one block
        T, T2 = TT[0], TT[1]
        for i in range(ch * CHUNK, min(k, ch * CHUNK + CHUNK)):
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


@njit(parallel=True, cache=True)
def direction_rhs(Rinv, lam, G, ds, r):
    """The block part of the Newton right-hand side, fused: X = λ ⋄ ds (X_ab = 2 ds_ab /
    (λ_a + λ_b)) and U = Rinvᵀ X Rinv + Gᵀ r G (= W⁻¹(λ⋄ds) + (WᵀW)⁻¹ r_z), each (k, p, p).
    Sizes 3 and 6 are compiled with p constant (as in :func:`nt_scaling`)."""
    k, p, _ = Rinv.shape
    X = np.empty((k, p, p))
    U = np.empty((k, p, p))
    if p == 6:
        _direction_rhs(Rinv, lam, G, ds, r, X, U, 6)
    elif p == 3:
        _direction_rhs(Rinv, lam, G, ds, r, X, U, 3)
    else:
        _direction_rhs(Rinv, lam, G, ds, r, X, U, p)
    return X, U


@njit(cache=True, inline="always")
def _sym_times(T, B, transpose, out, p):
    """out = sym(T Bᵀ) if ``transpose`` else sym(T B), for p×p matrices (symmetric up to
    rounding in exact arithmetic: the symmetrization removes the rounding)."""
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


@njit(cache=True, inline="always")
def _direction_blocks(Rinv, X, r, Mdd, full, dS, dY, st, zt, p):
    k = Rinv.shape[0]
    for ch in prange((k + CHUNK - 1) // CHUNK):
        T = np.empty((p, p))
        D = np.empty((p, p))
        for i in range(ch * CHUNK, min(k, ch * CHUNK + CHUNK)):
            for a in range(p):
                for b in range(a, p):
                    v = -0.5 * (r[i, a, b] + r[i, b, a]) + 0.5 * (Mdd[i, a, b] + Mdd[i, b, a])
                    D[a, b] = v
                    D[b, a] = v
            if full:
                for a in range(p):
                    for b in range(p):
                        dS[i, a, b] = D[a, b]
            for a in range(p):          # T = Rinv ΔS
                for b in range(p):
                    acc = 0.0
                    for t in range(p):
                        acc += Rinv[i, a, t] * D[t, b]
                    T[a, b] = acc
            _sym_times(T, Rinv[i], True, st[i], p)      # s̃ = sym(T Rinvᵀ)
            for a in range(p):
                for b in range(p):
                    zt[i, a, b] = X[i, a, b] - st[i, a, b]
            if full:
                for a in range(p):          # T = Rinvᵀ z̃
                    for b in range(p):
                        acc = 0.0
                        for t in range(p):
                            acc += Rinv[i, t, a] * zt[i, t, b]
                        T[a, b] = acc
                _sym_times(T, Rinv[i], False, dY[i], p)     # ΔY = sym(T Rinv)


@njit(parallel=True, cache=True)
def direction_blocks(Rinv, X, r, Mdd, full=True):
    """The block part of a Newton step from Δx, fused: ΔS = sym(−r + M_lin(Δx)), the scaled
    s̃ = sym(Rinv ΔS Rinvᵀ) (W⁻ᵀΔs), z̃ = X − s̃ (WΔz) and ΔY = sym(Rinvᵀ z̃ Rinv) (k, p, p).
    Without ``full`` (the predictor, whose step only sets the corrector) ΔS and ΔY are not
    returned (arrays of length 0) and ΔY is not computed. Sizes 3 and 6 are compiled with p
    constant (as in :func:`nt_scaling`)."""
    k, p, _ = Rinv.shape
    kf = k if full else 0
    dS = np.empty((kf, p, p))
    dY = np.empty((kf, p, p))
    st = np.empty((k, p, p))
    zt = np.empty((k, p, p))
    if p == 6:
        _direction_blocks(Rinv, X, r, Mdd, full, dS, dY, st, zt, 6)
    elif p == 3:
        _direction_blocks(Rinv, X, r, Mdd, full, dS, dY, st, zt, 3)
    else:
        _direction_blocks(Rinv, X, r, Mdd, full, dS, dY, st, zt, p)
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


@njit(cache=True, inline="always")
def _corrector_target(lam, st, zt, smu, out, p):
    for i in prange(st.shape[0]):
        _sym_times(st[i], zt[i], False, out[i], p)
        for a in range(p):
            for b in range(p):
                out[i, a, b] = -out[i, a, b]
            out[i, a, a] += smu - lam[i, a] * lam[i, a]


@njit(parallel=True, cache=True)
def corrector_target(lam, st, zt, smu):
    """Mehrotra's complementarity target per block: −diag(λ)² − sym(s̃ z̃) + σμ I (k, p, p),
    with s̃, z̃ the (symmetric) scaled affine directions (sizes 3 and 6 compiled with p
    constant, as in :func:`nt_scaling`)."""
    k, p, _ = st.shape
    out = np.empty((k, p, p))
    if p == 6:
        _corrector_target(lam, st, zt, smu, out, 6)
    elif p == 3:
        _corrector_target(lam, st, zt, smu, out, 3)
    else:
        _corrector_target(lam, st, zt, smu, out, p)
    return out


@njit(cache=True, inline="always")
def _block_steps(lam, D, out, p, pairs):
    k = D.shape[0]
    for ch in prange((k + CHUNK - 1) // CHUNK):
        E = np.empty((p, p))
        V = np.empty((p, p))
        L = np.zeros((p, p))
        w = np.empty(p)
        for i in range(ch * CHUNK, min(k, ch * CHUNK + CHUNK)):
            _scaled_block(lam, D, i, E, p)
            for a in range(p):
                V[a, a] = E[a, a] + 1.0
                for b in range(a + 1, p):
                    V[a, b] = E[a, b]
                    V[b, a] = E[a, b]
            if _chol(V, L):
                out[i] = 1.0
                continue
            _jacobi(E, V, w, pairs, 30, 0.0, False)
            m = w.min()
            out[i] = min(1.0, -1.0 / m) if m < 0.0 else 1.0


@njit(parallel=True, cache=True)
def block_steps(lam, D, pairs):
    """Per block, the largest α ≤ 1 with diag(λ_i) + α D_i ⪰ 0 (k,) (Jacobi eigenvalues of
    diag(λ)^{-1/2} sym(D_i) diag(λ)^{-1/2}; 1 where the whole step stays inside)."""
    k, p, _ = D.shape
    out = np.ones(k)
    if p == 6:
        _block_steps(lam, D, out, 6, _RR6)
    elif p == 3:
        _block_steps(lam, D, out, 3, _RR3)
    else:
        _block_steps(lam, D, out, p, pairs)
    return out


@njit(cache=True, inline="always")
def _centrality_correction(lam, st, zt, at, lo, hi, out, p, pairs):
    k = st.shape[0]
    for ch in prange((k + CHUNK - 1) // CHUNK):
        Sx = np.empty((p, p))
        Zx = np.empty((p, p))
        Vm = np.empty((p, p))
        Q = np.empty((p, p))
        w = np.empty(p)
        c = np.empty(p)
        for i in range(ch * CHUNK, min(k, ch * CHUNK + CHUNK)):
            for a in range(p):
                for b in range(p):
                    Sx[a, b] = at * st[i, a, b]
                    Zx[a, b] = at * zt[i, a, b]
                Sx[a, a] += lam[i, a]
                Zx[a, a] += lam[i, a]
            _sym_times(Sx, Zx, False, Vm, p)
            inside = True            # Gershgorin: every eigenvalue of V within [lo, hi]
            for a in range(p):
                r = 0.0
                for b in range(p):
                    if b != a:
                        r += abs(Vm[a, b])
                if Vm[a, a] - r < lo or Vm[a, a] + r > hi:
                    inside = False
            if inside:
                continue
            _jacobi(Vm, Q, w, pairs)
            any_c = False
            for a in range(p):
                v = w[a]
                if v < lo:
                    c[a] = lo - v
                elif v > hi:
                    c[a] = max(hi - v, -hi)
                else:
                    c[a] = 0.0
                if c[a] != 0.0:
                    any_c = True
            if not any_c:
                continue
            for a in range(p):
                for b in range(a, p):
                    acc = 0.0
                    for t in range(p):
                        acc += Q[a, t] * c[t] * Q[b, t]
                    out[i, a, b] = acc
                    out[i, b, a] = acc


@njit(parallel=True, cache=True)
def centrality_correction(lam, st, zt, at, lo, hi, pairs):
    """Gondzio's centrality correction per block in the scaled space (k, p, p): with the trial
    scaled iterates s = diag(λ) + at·s̃ and z = diag(λ) + at·z̃ and V = sym(s z) = Q diag(v) Qᵀ,
    the correction is Q diag(c) Qᵀ with c = lo − v where v < lo, max(hi − v, −hi) where
    v > hi, 0 between (blocks whose Gershgorin discs of V lie in [lo, hi] are zero without a
    decomposition). Sizes 3 and 6 compiled with p constant (as in :func:`nt_scaling`)."""
    k, p, _ = st.shape
    out = np.zeros((k, p, p))
    if p == 6:
        _centrality_correction(lam, st, zt, at, lo, hi, out, 6, _RR6)
    elif p == 3:
        _centrality_correction(lam, st, zt, at, lo, hi, out, 3, _RR3)
    else:
        _centrality_correction(lam, st, zt, at, lo, hi, out, p, pairs)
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


@njit(cache=True, inline="always")
def _lower_bound(indices, lo, hi, r):
    """The first position in ``indices[lo:hi]`` (sorted) whose value is ≥ r (hi if none)."""
    while lo < hi:
        mid = (lo + hi) // 2
        if indices[mid] < r:
            lo = mid + 1
        else:
            hi = mid
    return lo


@njit(parallel=True, cache=True)
def csc_positions(indptr, indices, rows, cols):
    """Position in a CSC pattern (sorted row indices per column) of every (rows[j], cols[j])."""
    n = rows.shape[0]
    out = np.empty(n, dtype=np.int64)
    for j in prange(n):
        c = cols[j]
        out[j] = _lower_bound(indices, indptr[c], indptr[c + 1], rows[j])
    return out


@njit(parallel=True, cache=True)
def block_positions(indptr, indices, cols):
    """Positions in a lower-triangular CSC pattern (sorted row indices per column) of every
    block's packed local lower triangle (k, nl(nl+1)/2, as :func:`local_schur`): entry (c, e),
    e ≤ c, pairs row cols[i, c] with column cols[i, e]; −1 where that falls above the diagonal
    (padding: a block's sorted columns are padded with its first one). Along one local column
    the rows rise with c, so each search starts where the previous one ended (and from the
    column's start again where the padding steps back)."""
    k, nl = cols.shape
    out = np.empty((k, nl * (nl + 1) // 2), dtype=np.int64)
    for i in prange(k):
        for e in range(nl):
            col = cols[i, e]
            start, end = indptr[col], indptr[col + 1]
            lo = start
            prev = -1
            for c in range(e, nl):
                r = cols[i, c]
                o = c * (c + 1) // 2 + e
                if r < col:
                    out[i, o] = -1
                    continue
                if r < prev:
                    lo = start
                prev = r
                lo = _lower_bound(indices, lo, end, r)
                out[i, o] = lo
    return out


@njit(cache=True)
def scatter_add(data, pos, vals):
    """data[pos[j]] += vals[j] for every j with pos[j] ≥ 0 (serial: positions repeat)."""
    for j in range(pos.shape[0]):
        q = pos[j]
        if q >= 0:
            data[q] += vals[j]
