"""Surface points as linear functions of the cage vertices: a sparse ``W (len(P), n_cage)``
with ``W @ CV == P`` at rest and ``Φ(P) = W @ U`` for a deformed cage ``U (n_cage, 3)``.

Barycentric (points inside the cage): the point p in tet j = (v0, v1, v2, v3) has
coordinates λ with λ_{1..3} = D_j⁻¹ (p − v0), λ_0 = 1 − Σλ, D_j = [v1−v0, v2−v0, v3−v0];
the row of W holds λ at the tet's four vertices, so Φ(p) is the simplicial map's value.

Linear moving least squares (points the cage does not contain): with the k nearest cage
vertices x_i and weights θ_i = 1/(|x_i − p|² + ε²), the affine map a minimizing
Σ θ_i |a(x_i) − u_i|² evaluated at p is a(p) = e₄ᵀ G⁻¹ Xᵀ Θ u with X rows [(x_i − p)/s, 1],
G = Xᵀ Θ X, so the weights are w = Θ X G⁻¹ e₄. They reproduce every affine function exactly
(W (CV M + t) = P M + t) and sum to 1. s and ε are set from the neighbour distances, only
for conditioning.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.spatial import cKDTree

from ..errors import MeshError


def _check(CV, CT, P):
    CV = np.ascontiguousarray(CV, dtype=float)
    CT = np.ascontiguousarray(CT, dtype=np.int64)
    P = np.ascontiguousarray(P, dtype=float).reshape(-1, 3)
    if len(CV) == 0 or len(CT) == 0:
        raise MeshError("the cage is empty")
    if CT.min() < 0 or CT.max() >= len(CV):
        raise MeshError(f"cage tets index past its {len(CV)} vertices")
    return CV, CT, P


def locate(CV: np.ndarray, CT: np.ndarray, P: np.ndarray, tol: float = 1e-10,
           k: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """For each point, a tet of the cage containing it: ``tet (n,)`` (−1 where none) and the
    barycentrics ``bary (n, 4)`` in it. A point counts as inside when every barycentric is
    ≥ −tol (pass a negative tol to ask for strictly inside). Candidates are the tets with the
    nearest centroids (8, then 32, 128, ..., finally all), among which the one with the
    largest smallest barycentric is kept. Points that the first candidates miss are tested
    against the cage's boundary surface first (ray-cast occupancy and distance, open3d), and
    those clearly outside are not searched further: with an interior cage half the surface
    lies outside, and searching all tets for each of them dominated the embedding's time."""
    CV, CT, P = _check(CV, CT, P)
    m = len(CT)
    X = CV[CT]
    D = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    det = np.linalg.det(D)
    good = np.abs(det) > 0
    Dinv = np.zeros_like(D)
    Dinv[good] = np.linalg.inv(D[good])
    tree = cKDTree(X.mean(axis=1))
    tet = np.full(len(P), -1, dtype=np.int64)
    bary = np.zeros((len(P), 4))
    todo = np.arange(len(P))
    while len(todo):
        kk = min(k, m)
        _, cand = tree.query(P[todo], k=kk)
        cand = np.asarray(cand).reshape(len(todo), kk)
        step = max(1, 160_000 // kk)  # bounded memory: rows × candidates stays below 160k
        for start in range(0, len(todo), step):
            sl = slice(start, start + step)
            c = cand[sl]
            lam = np.einsum("rkab,rkb->rka", Dinv[c], P[todo[sl], None, :] - X[c, 0])
            lam = np.concatenate([1 - lam.sum(axis=2, keepdims=True), lam], axis=2)
            score = np.where(good[c], lam.min(axis=2), -np.inf)
            best = np.argmax(score, axis=1)
            ok = score[np.arange(len(c)), best] >= -tol
            idx = todo[sl][ok]
            tet[idx] = c[ok, best[ok]]
            bary[idx] = lam[ok, best[ok]]
        todo = todo[tet[todo] < 0]
        if kk == m:
            break
        if kk == min(8, m) and len(todo):
            todo = todo[~_clearly_outside(CV, CT, P[todo])]
        k *= 4
    return tet, bary


def _clearly_outside(CV: np.ndarray, CT: np.ndarray, P: np.ndarray, rel: float = 1e-5) -> np.ndarray:
    """Mask of the points outside the cage's boundary surface by more than ``rel`` × its
    bounding-box diagonal (ray-cast occupancy and distance, open3d)."""
    import open3d as o3d

    from .tetmesh import boundary_faces

    F = boundary_faces(CT)
    origin = CV.mean(axis=0)
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor((CV - origin).astype(np.float32)),
                        o3d.core.Tensor(F.astype(np.uint32)))
    Q = o3d.core.Tensor((P - origin).astype(np.float32))
    inside = scene.compute_occupancy(Q).numpy() > 0.5
    dist = scene.compute_distance(Q).numpy()
    diag = float(np.linalg.norm(CV.max(axis=0) - CV.min(axis=0)))
    # float32 ray casting: keep everything within a generous band of the boundary
    return ~inside & (dist > rel * diag)


def barycentric_embedding(CV: np.ndarray, CT: np.ndarray, P: np.ndarray, tol: float = 1e-10) -> sp.csr_matrix:
    """``W (len(P), n_cage)`` of barycentric coordinates; every point must lie in the cage."""
    CV, CT, P = _check(CV, CT, P)
    tet, bary = locate(CV, CT, P, tol)
    out = tet < 0
    if out.any():
        i = int(np.flatnonzero(out)[0])
        raise MeshError(f"{int(out.sum())} points lie outside the cage (first is point {i} at "
                        f"{P[i].round(6).tolist()}); use embed() (MLS) or a larger cage margin")
    rows = np.repeat(np.arange(len(P)), 4)
    return sp.csr_matrix((bary.ravel(), (rows, CT[tet].ravel())), shape=(len(P), len(CV)))


def mls_embedding(CV: np.ndarray, CT: np.ndarray, P: np.ndarray, k: int = 16) -> sp.csr_matrix:
    """``W (len(P), n_cage)`` of linear moving-least-squares coordinates (see module doc)
    on the k nearest cage vertices; exact for affine functions."""
    CV, CT, P = _check(CV, CT, P)
    W = sp.csr_matrix((len(P), len(CV)))
    if len(P) == 0:
        return W
    if len(CV) < 4:
        raise MeshError(f"MLS coordinates need at least 4 cage vertices, got {len(CV)}")
    tree = cKDTree(CV)
    rows_all, cols_all, vals_all = [], [], []
    todo = np.arange(len(P))
    k = min(k, len(CV))
    while len(todo):
        d, nb = tree.query(P[todo], k=k)
        d, nb = d.reshape(len(todo), k), nb.reshape(len(todo), k)
        s = np.maximum(d[:, -1:], 1e-300)
        eps2 = (0.1 * np.median(d, axis=1, keepdims=True) / s) ** 2 + 1e-12
        dn = d / s
        theta = 1.0 / (dn ** 2 + eps2)
        X = np.concatenate([(CV[nb] - P[todo, None, :]) / s[:, :, None], np.ones((len(todo), k, 1))], axis=2)
        G = np.einsum("rka,rk,rkb->rab", X, theta, X)
        cond = np.linalg.cond(G)
        ok = np.isfinite(cond) & (cond < 1e10)
        if k == len(CV):
            if not ok.all():
                raise MeshError("MLS coordinates: the cage vertices are coplanar; use a 3D cage")
        y = np.zeros((len(todo), 4))
        y[ok] = np.linalg.solve(G[ok], np.broadcast_to(np.eye(4)[3], (int(ok.sum()), 4))[..., None])[..., 0]
        w = theta * np.einsum("rka,ra->rk", X, y)
        rows_all.append(np.repeat(todo[ok], k))
        cols_all.append(nb[ok].ravel())
        vals_all.append(w[ok].ravel())
        todo = todo[~ok]
        k = min(2 * k, len(CV))
    rows, cols, vals = np.concatenate(rows_all), np.concatenate(cols_all), np.concatenate(vals_all)
    return sp.csr_matrix((vals, (rows, cols)), shape=(len(P), len(CV)))


def embed(CV: np.ndarray, CT: np.ndarray, P: np.ndarray, k: int = 16,
          tol: float = 1e-10) -> sp.csr_matrix:
    """``W (len(P), n_cage)``: barycentric rows for the points in the cage, MLS rows for the
    rest (``embedding_is_contained`` tells which)."""
    CV, CT, P = _check(CV, CT, P)
    tet, bary = locate(CV, CT, P, tol)
    inside = tet >= 0
    rows = np.repeat(np.flatnonzero(inside), 4)
    W = sp.csr_matrix((bary[inside].ravel(), (rows, CT[tet[inside]].ravel())), shape=(len(P), len(CV)))
    if (~inside).any():
        out = np.flatnonzero(~inside)
        Wm = mls_embedding(CV, CT, P[out], k).tocoo()
        W = W + sp.csr_matrix((Wm.data, (out[Wm.row], Wm.col)), shape=W.shape)
    return W.tocsr()


def embedding_is_contained(CV: np.ndarray, CT: np.ndarray, P: np.ndarray, tol: float = 1e-10) -> np.ndarray:
    """Mask ``(len(P),)`` of the points the cage contains (barycentric rows in ``embed``)."""
    return locate(CV, CT, P, tol)[0] >= 0
