"""Laplace–Beltrami eigenpairs and scale-normalized heat kernel signatures (Sun et al. 2009).

Discretization (meshes): the cotangent stiffness matrix ``L (n, n)``, symmetric positive
semidefinite, ``L_ij = −½(cot α_ij + cot β_ij)``, ``L_ii = −Σ_j L_ij``, and the lumped
(barycentric) mass ``M = diag(area of the adjacent triangles / 3)``. The eigenpairs solve
``L φ = λ M φ`` with ``φᵀ M φ = 1`` (shift-invert Lanczos about a small negative shift, so
``L − σM`` is positive definite and the zero eigenvalue is found too).

Point clouds (no faces): a Belkin–Niyogi heat-kernel graph Laplacian on the k-nearest-
neighbour graph, ``L_ij = −a_i a_j exp(−|x_i − x_j|²/4h)/(4π h²)`` (symmetrized), with
per-point areas ``a_i = π r_i² / k`` from the distance r_i to the k-th neighbour and
``h = mean(r_i²)/4``; ``M = diag(a)``. It converges to the Laplace–Beltrami operator as the
sampling gets denser, so its signatures are comparable to a mesh's only approximately.

Heat kernel signature: ``h(x, t) = Σ_i exp(−λ_i t) φ_i(x)²``. Under a uniform scaling by c,
λ → λ/c², φ² → φ²/c² and the area A → c²A. We therefore measure time in area units,
``t = τ·A`` (τ dimensionless), and divide each time column by its heat trace
``Z(t) = Σ_i exp(−λ_i t) = ∫ h(x, t) dA``, times A: ``ĥ(x, τ) = A h(x, τA) / Z(τA)``.
ĥ is invariant to uniform scaling and its area-weighted mean over the surface is 1 for every τ.
Default times: n_times log-spaced τ from 4 ln10 / (A λ_k) to 4 ln10 / (A λ_2) (Sun et al.'s
range, in area units); pass the same ``times`` for the shapes you compare (``hks_pair``).
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.spatial import cKDTree

from ..errors import MeshError
from ..metrics import triangle_areas


def cotangent_laplacian(V: np.ndarray, F: np.ndarray) -> sp.csr_matrix:
    """Cotangent stiffness ``L (n, n)`` (PSD, rows sum to 0); see the module docstring."""
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    n = len(V)
    rows, cols, vals = [], [], []
    for k in range(3):  # the angle at corner k is opposite edge (i, j)
        i, j, o = F[:, (k + 1) % 3], F[:, (k + 2) % 3], F[:, k]
        a, b = V[i] - V[o], V[j] - V[o]
        cross = np.linalg.norm(np.cross(a, b), axis=1)
        # degenerate triangles would give infinite cotangents; floor the sine part
        cot = np.einsum("ij,ij->i", a, b) / np.maximum(cross, 1e-12 * np.max(cross, initial=1.0))
        rows += [i, j]
        cols += [j, i]
        vals += [-0.5 * cot, -0.5 * cot]
    rows, cols, vals = np.concatenate(rows), np.concatenate(cols), np.concatenate(vals)
    L = sp.csr_matrix((vals, (rows, cols)), shape=(n, n))
    return (L - sp.diags(np.asarray(L.sum(axis=1)).ravel())).tocsr()


def mass_matrix(V: np.ndarray, F: np.ndarray) -> sp.dia_matrix:
    """Lumped barycentric mass ``M (n, n)``: M_ii = Σ_{f ∋ i} area(f) / 3."""
    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    a = np.repeat(triangle_areas(V, F) / 3.0, 3)
    m = np.bincount(F.ravel(), weights=a, minlength=len(V))
    return sp.diags(m)


def point_cloud_laplacian(V: np.ndarray, k: int = 10) -> tuple[sp.csr_matrix, sp.dia_matrix]:
    """Belkin–Niyogi kNN heat-kernel Laplacian of a point cloud: ``(L, M)``; see module doc."""
    V = np.asarray(V, dtype=float)
    n = len(V)
    k = int(min(k, n - 1))
    if k < 3:
        raise MeshError(f"a point cloud Laplacian needs at least 4 points, got {n}")
    d, idx = cKDTree(V).query(V, k=k + 1)
    d, idx = d[:, 1:], idx[:, 1:]
    r2 = np.maximum(d[:, -1] ** 2, 1e-300)
    a = np.pi * r2 / k
    h = float(np.mean(r2)) / 4.0
    i = np.repeat(np.arange(n), k)
    j = idx.ravel()
    w = a[i] * a[j] * np.exp(-d.ravel() ** 2 / (4 * h)) / (4 * np.pi * h * h)
    K = sp.csr_matrix((w, (i, j)), shape=(n, n))
    K = 0.5 * (K + K.T)
    L = (sp.diags(np.asarray(K.sum(axis=1)).ravel()) - K).tocsr()
    return L, sp.diags(a)


def laplace_operators(V: np.ndarray, F: np.ndarray | None) -> tuple[sp.csr_matrix, sp.dia_matrix]:
    """``(L, M)``: cotangent + lumped mass for a mesh, the kNN fallback for a point cloud."""
    if F is None or len(F) == 0:
        return point_cloud_laplacian(V)
    return cotangent_laplacian(V, F), mass_matrix(V, F)


def laplace_eigenpairs(V: np.ndarray, F: np.ndarray | None, k: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """The k smallest eigenpairs of ``L φ = λ M φ``: ``evals (k,)`` ascending, ``evecs (n, k)``
    M-orthonormal. k is reduced to n − 2 on small meshes."""
    V = np.asarray(V, dtype=float)
    n = len(V)
    if n < 4:
        raise MeshError(f"Laplace eigenpairs need at least 4 vertices, got {n}")
    L, M = laplace_operators(V, F)
    m = M.diagonal()
    if np.any(m <= 0):
        # isolated vertices carry no area; a tiny mass keeps M positive definite
        m = np.where(m > 0, m, 1e-12 * m.max())
        M = sp.diags(m)
    k = int(min(k, n - 2))
    scale = float(L.diagonal().mean() / m.mean())  # typical eigenvalue size, for the shift
    sigma = -1e-6 * scale
    if n <= 400:
        import scipy.linalg as la

        evals, evecs = la.eigh(L.toarray(), np.diag(m))
        evals, evecs = evals[:k], evecs[:, :k]
    else:
        from threadpoolctl import threadpool_limits

        v0 = np.ones(n) / np.sqrt(n)  # fixed start vector: deterministic results
        # ARPACK's vector operations are too small for BLAS threads, which only spin: one
        # thread took a ninth of the CPU time of the default threads (human source, k = 100)
        with threadpool_limits(limits=1):
            evals, evecs = sla.eigsh(L.tocsc(), k=k, M=sp.csc_matrix(M), sigma=sigma, which="LM", v0=v0)
    order = np.argsort(evals)
    evals, evecs = np.maximum(evals[order], 0.0), evecs[:, order]
    evecs = evecs / np.sqrt(np.einsum("ik,i,ik->k", evecs, m, evecs))
    return evals, evecs


def surface_area(V: np.ndarray, F: np.ndarray | None) -> float:
    """Total area (the sum of the lumped masses for a point cloud)."""
    if F is None or len(F) == 0:
        return float(point_cloud_laplacian(V)[1].diagonal().sum())
    return float(triangle_areas(np.asarray(V, float), np.asarray(F, np.int64)).sum())


def hks_times(evals: np.ndarray, area: float, n_times: int = 16) -> np.ndarray:
    """Dimensionless times τ ``(n_times,)``, log-spaced over [4 ln10/(Aλ_k), 4 ln10/(Aλ_2)]."""
    lam = np.asarray(evals, dtype=float) * area
    pos = lam[lam > 1e-8 * max(lam.max(), 1e-300)]
    if len(pos) == 0:
        raise MeshError("the Laplacian has no positive eigenvalue; cannot choose HKS times")
    lo, hi = 4 * np.log(10) / pos.max(), 4 * np.log(10) / pos.min()
    if hi <= lo:
        hi = lo * 10
    return np.geomspace(lo, hi, n_times)


def hks_from_eigenpairs(evals: np.ndarray, evecs: np.ndarray, area: float,
                        times: np.ndarray) -> np.ndarray:
    """ĥ(x, τ) = A Σ_i e^{−λ_i τA} φ_i(x)² / Σ_i e^{−λ_i τA}: ``(n, len(times))``."""
    E = np.exp(-np.outer(evals * area, times))  # (k, n_times)
    E = E / E.sum(axis=0, keepdims=True)
    return area * (evecs ** 2) @ E


def hks(V: np.ndarray, F: np.ndarray | None, n_times: int = 16, k: int = 100,
        times: np.ndarray | None = None) -> np.ndarray:
    """Scale-normalized heat kernel signatures ``(n, n_times)`` (see the module docstring).

    ``times`` are dimensionless (area units); by default chosen from this shape's spectrum."""
    evals, evecs = laplace_eigenpairs(V, F, k)
    A = surface_area(V, F)
    if times is None:
        times = hks_times(evals, A, n_times)
    return hks_from_eigenpairs(evals, evecs, A, np.asarray(times, dtype=float))


def hks_pair(SV, SF, TV, TF, n_times: int = 16, k: int = 100,
             vertices: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Signatures of S and T on one common time grid (the overlap of both default ranges), so
    that ‖h_S(p) − h_T(p')‖ compares like with like: ``(n_S, n_times)``, ``(n_T, n_times)``.

    ``vertices``: a mesh with more vertices is decimated to about that many, its signatures
    computed there and carried back barycentrically (mesh.decimate); None: full resolution."""
    from .decimate import carry_back, decimate

    def reduced(V, F):
        if vertices is None or F is None or len(F) == 0 or len(V) <= vertices:
            return V, F
        return decimate(V, F, vertices)

    (rS, fS), (rT, fT) = reduced(SV, SF), reduced(TV, TF)
    eS, vS = laplace_eigenpairs(rS, fS, k)
    eT, vT = laplace_eigenpairs(rT, fT, k)
    aS, aT = surface_area(rS, fS), surface_area(rT, fT)
    tS, tT = hks_times(eS, aS, 2), hks_times(eT, aT, 2)
    lo, hi = max(tS[0], tT[0]), min(tS[-1], tT[-1])
    if hi <= lo:
        lo, hi = min(tS[0], tT[0]), max(tS[-1], tT[-1])
    times = np.geomspace(lo, hi, n_times)
    hS, hT = hks_from_eigenpairs(eS, vS, aS, times), hks_from_eigenpairs(eT, vT, aT, times)
    if rS is not SV:
        hS = carry_back(SV, rS, fS, hS)
    if rT is not TV:
        hT = carry_back(TV, rT, fT, hT)
    return hS, hT
