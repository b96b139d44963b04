"""Initial alignment of a source surface S into a target T by a similarity x ↦ s R x + t.

``similarity``: centre both on their centroids, scale by the ratio of RMS radii, and try the
24 proper rotations that map the PCA frame of S onto the PCA frame of T up to axis signs and
order (this covers every sign hypothesis; orders matter when principal values are close).
Each hypothesis is ranked by a short symmetric similarity ICP on a quarter of the samples
(closest points both ways, pairs beyond 2.5× the median distance trimmed, Umeyama's closed
form); the best ones (at most 3, within 1.2× the best ranking RMS) are refined on all
samples, the one with the smallest symmetric RMS of closest-point distances wins, and a few
iterations on all vertices polish it.
``global``: S pre-scaled by the RMS-radius ratio, open3d FPFH features + RANSAC (rigid), then
the same similarity ICP; the better of that and the ``similarity`` result is kept.
``none``: the identity.

All fits use up to ``max_points`` samples of each vertex set, drawn with ``seed``; the same
inputs and seed give the same matrix. ``rmse`` is the symmetric RMS of exact point-to-surface
distances over all vertices (vertex of S to T and vertex of T to S) after alignment,
``fitness`` the fraction of those distances below 1% of T's bounding-box diagonal.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

from ..errors import ConfigError
from ..mesh.closest import SurfaceIndex
from ..sv.polar import closest_rotation

METHODS = ("similarity", "global", "none")


@dataclass
class Alignment:
    """``matrix (4, 4)`` = [s R | t] with det R = +1 mapping source into target; ``scale`` s,
    ``rmse`` symmetric RMS distance after alignment, ``fitness`` in [0, 1], ``method``."""

    matrix: np.ndarray
    scale: float
    rmse: float
    fitness: float
    method: str
    rmse_relative: float = float("nan")  # rmse / diagonal of T's bounding box

    @property
    def rotation(self) -> np.ndarray:
        return self.matrix[:3, :3] / self.scale

    @property
    def translation(self) -> np.ndarray:
        return self.matrix[:3, 3]

    def apply(self, V: np.ndarray) -> np.ndarray:
        """The aligned points ``s R V + t``: ``(n, 3)``."""
        return np.asarray(V, float) @ self.matrix[:3, :3].T + self.matrix[:3, 3]


def _similarity(scale, R, t):
    return _similarity_batch(np.array([scale], float), np.asarray(R, float)[None], np.asarray(t, float)[None])[0]


def umeyama(X: np.ndarray, Y: np.ndarray, w: np.ndarray | None = None) -> tuple[float, np.ndarray, np.ndarray]:
    """Weighted least-squares similarity ``Y ≈ s R X + t`` (Umeyama 1991), det R = +1."""
    w = np.ones(len(X)) if w is None else np.asarray(w, float)
    s, R, t = umeyama_batch(np.asarray(X, float)[None], np.asarray(Y, float)[None], w[None])
    return float(s[0]), R[0], t[0]


def umeyama_batch(X: np.ndarray, Y: np.ndarray, w: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`umeyama` of ``h`` point sets at once: ``X, Y (h, N, 3)``, weights ``w (h, N) ≥ 0``
    (a 0 leaves the pair out); returns ``s (h,)``, ``R (h, 3, 3)``, ``t (h, 3)``."""
    w = w / w.sum(axis=1, keepdims=True)
    mx, my = np.einsum("hn,hnd->hd", w, X), np.einsum("hn,hnd->hd", w, Y)
    Xc, Yc = X - mx[:, None], Y - my[:, None]
    C = np.swapaxes(Yc * w[..., None], 1, 2) @ Xc      # Σ_n w_n (y_n − m_y)(x_n − m_x)ᵀ
    U, S, Vt = np.linalg.svd(C)
    D = np.ones((len(X), 3))
    sign = np.sign(np.linalg.det(U) * np.linalg.det(Vt))
    D[:, 2] = np.where(sign == 0, 1.0, sign)
    R = U @ (D[..., None] * Vt)
    var = np.einsum("hn,hn->h", w, (Xc ** 2).sum(axis=2))
    s = np.where(var > 0, (S * D).sum(axis=1) / np.where(var > 0, var, 1.0), 1.0)
    return s, R, my - s[:, None] * np.einsum("hij,hj->hi", R, mx)


def similarity_icp(X: np.ndarray, Y: np.ndarray, M0: np.ndarray, iters: int = 40,
                   trim: float = 2.5, tree_Y: cKDTree | None = None,
                   tree_X: cKDTree | None = None) -> tuple[np.ndarray, float]:
    """Symmetric similarity ICP of point sets ``X`` into ``Y`` from ``M0 (4, 4)``:
    returns the matrix and the final symmetric RMS of nearest-point distances."""
    M, rms = similarity_icp_batch(X, Y, M0[None], iters, trim, tree_Y, tree_X)
    return M[0], float(rms[0])


def similarity_icp_batch(X: np.ndarray, Y: np.ndarray, M0: np.ndarray, iters: int = 40, trim: float = 2.5,
                         tree_Y: cKDTree | None = None, tree_X: cKDTree | None = None):
    """:func:`similarity_icp` from ``h`` starts ``M0 (h, 4, 4)`` at once: ``(M (h, 4, 4), rms (h,))``.

    Each iteration pairs every x with its nearest y and every y with its nearest x, drops the
    pairs beyond ``trim`` times the median distance of their direction and fits the similarity
    of the rest (:func:`umeyama_batch`); a start stops once its RMS changes by at most 1e-6
    (relative). The nearest x of y under M is the nearest x of M⁻¹y (a similarity scales all
    distances alike), so both directions query fixed trees, all starts in one query each."""
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    tree_Y = tree_Y or cKDTree(Y)
    tree_X = tree_X or cKDTree(X)
    M = np.array(M0, float).reshape(-1, 4, 4)
    going = np.ones(len(M), bool)
    prev = np.full(len(M), np.inf)
    n, m = len(X), len(Y)
    for _ in range(iters):
        idx = np.flatnonzero(going)
        if len(idx) == 0:
            break
        Xm, d1, i1, d2, i2 = _nearest_both(X, Y, M[idx], tree_X, tree_Y)
        rms = np.sqrt(0.5 * (np.mean(d1 ** 2, axis=1) + np.mean(d2 ** 2, axis=1)))
        k1 = d1 <= trim * np.median(d1, axis=1, keepdims=True) + 1e-300
        k2 = d2 <= trim * np.median(d2, axis=1, keepdims=True) + 1e-300
        src = np.concatenate([np.broadcast_to(X, (len(idx), n, 3)), X[i2]], axis=1)
        dst = np.concatenate([Y[i1], np.broadcast_to(Y, (len(idx), m, 3))], axis=1)
        s, R, t = umeyama_batch(src, dst, np.concatenate([k1, k2], axis=1).astype(float))
        M[idx] = _similarity_batch(s, R, t)
        done = np.abs(prev[idx] - rms) <= 1e-6 * np.maximum(rms, 1e-300)
        prev[idx] = rms
        going[idx[done]] = False
    _, d1, _, d2, _ = _nearest_both(X, Y, M, tree_X, tree_Y)
    return M, np.sqrt(0.5 * (np.mean(d1 ** 2, axis=1) + np.mean(d2 ** 2, axis=1)))


def _nearest_both(X, Y, M, tree_X, tree_Y):
    """For similarities ``M (h, 4, 4)``: ``X`` mapped ``(h, n, 3)``, each mapped x's nearest y
    (distance, index ``(h, n)``) and each y's nearest mapped x (``(h, m)``)."""
    h, n, m = len(M), len(X), len(Y)
    A, t = M[:, :3, :3], M[:, :3, 3]
    Xm = X @ np.swapaxes(A, 1, 2) + t[:, None]
    d1, i1 = tree_Y.query(Xm.reshape(-1, 3))
    Yb = (Y[None] - t[:, None]) @ np.swapaxes(np.linalg.inv(A), 1, 2)   # M⁻¹ y
    _, i2 = tree_X.query(Yb.reshape(-1, 3))
    i2 = i2.reshape(h, m)
    d2 = np.linalg.norm(np.take_along_axis(Xm, i2[..., None], axis=1) - Y[None], axis=2)
    return Xm, d1.reshape(h, n), i1.reshape(h, n), d2, i2


def _similarity_batch(s, R, t):
    """``(h, 4, 4)`` matrices [s R | t] of ``s (h,)``, ``R (h, 3, 3)``, ``t (h, 3)``."""
    M = np.zeros((len(s), 4, 4))
    M[:, :3, :3] = s[:, None, None] * R
    M[:, :3, 3] = t
    M[:, 3, 3] = 1.0
    return M


def _proper_signed_permutations() -> list[np.ndarray]:
    out = []
    for perm in itertools.permutations(range(3)):
        for signs in itertools.product((1.0, -1.0), repeat=3):
            Q = np.zeros((3, 3))
            Q[np.arange(3), perm] = signs
            if np.linalg.det(Q) > 0:
                out.append(Q)
    return out


def _pca(X):
    c = X.mean(axis=0)
    evals, evecs = np.linalg.eigh(np.cov((X - c).T))
    return c, evecs[:, ::-1]


def _sample(V, n, rng):
    if len(V) <= n:
        return V
    return V[np.sort(rng.choice(len(V), n, replace=False))]


def _similarity_init(X, Y, tree_Y, rank_iters=15, refine=3, within=np.inf):
    cX, PX = _pca(X)
    cY, PY = _pca(Y)
    rX = np.sqrt(np.mean(np.sum((X - cX) ** 2, axis=1)))
    rY = np.sqrt(np.mean(np.sum((Y - cY) ** 2, axis=1)))
    s0 = rY / rX
    # a short ICP on a quarter of the points ranks the 24 hypotheses; the best (at most 3, within
    # ``within`` of the best ranking RMS) are refined
    Xq, Yq = X[::4], Y[::4]
    starts = []
    for Q in _proper_signed_permutations():
        R = PY @ Q @ PX.T
        if np.linalg.det(R) < 0:  # PCA frames may be left-handed; keep rotations proper
            R = PY @ Q @ np.diag([1, 1, -1.0]) @ PX.T
        starts.append(_similarity(s0, R, cY - s0 * R @ cX))
    ranked_M, ranked_rms = similarity_icp_batch(Xq, Yq, np.stack(starts), iters=rank_iters, tree_Y=cKDTree(Yq))
    order = sorted(range(len(starts)), key=lambda i: (ranked_rms[i], i))
    order = [i for i in order[:refine] if ranked_rms[i] <= within * ranked_rms[order[0]]]
    refined_M, refined_rms = similarity_icp_batch(X, Y, ranked_M[order], tree_Y=tree_Y)
    best = None
    for M, rms in zip(refined_M, refined_rms):
        if best is None or rms < best[1] - 1e-12 * rms:
            best = (M, float(rms))
    return best


def _global_init(X, Y, tree_Y, seed):
    import open3d as o3d

    cX, cY = X.mean(axis=0), Y.mean(axis=0)
    rX = np.sqrt(np.mean(np.sum((X - cX) ** 2, axis=1)))
    rY = np.sqrt(np.mean(np.sum((Y - cY) ** 2, axis=1)))
    s0 = rY / rX
    Xs = (X - cX) * s0 + cY
    voxel = 0.05 * rY

    def prep(P):
        pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(P))
        pc = pc.voxel_down_sample(voxel)
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel, max_nn=30))
        f = o3d.pipelines.registration.compute_fpfh_feature(
            pc, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel, max_nn=100))
        return pc, f

    reg = o3d.pipelines.registration
    o3d.utility.random.seed(int(seed))
    (ps, fs), (pt, ft) = prep(Xs), prep(Y)
    res = reg.registration_ransac_based_on_feature_matching(
        ps, pt, fs, ft, True, 1.5 * voxel, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(1.5 * voxel)],
        reg.RANSACConvergenceCriteria(100000, 0.999))
    T = np.asarray(res.transformation)
    pre = _similarity(s0, np.eye(3), cY - s0 * cX)
    return similarity_icp(X, Y, T @ pre, tree_Y=tree_Y)


def align(S_V: np.ndarray, S_F: np.ndarray | None, T_V: np.ndarray, T_F: np.ndarray | None,
          method: str = "similarity", seed: int = 0, max_points: int = 2000, rank_iters: int = 15,
          refine: int = 3, within: float = 1.2, polish_iters: int = 8,
          target_index: SurfaceIndex | None = None) -> Alignment:
    """Similarity bringing S into register with T (see the module docstring).

    Parameters
    ----------
    S_V, S_F, T_V, T_F : the source (n_S, 3), (m_S, 3) and target (n_T, 3), (m_T, 3) or None
    method : "similarity", "global" or "none"
    seed : the sampling seed
    max_points : samples of each vertex set for the hypotheses
    rank_iters : ICP iterations that rank the 24 hypotheses (on a quarter of the samples)
    refine, within : at most ``refine`` of the best-ranked hypotheses are refined, those whose
        ranking RMS is within ``within`` times the best one's (human test pair: 2 of 3, the same
        matrix as refining all 3)
    polish_iters : iterations of the final ICP on all vertices (trimmed, so it does not lower
        the untrimmed RMS monotonically: on the human test pair 8 iterations end at 0.0408 of
        the diagonal, 20 at 0.0411)
    target_index : T's SurfaceIndex if the caller has one (built otherwise)

    Returns
    -------
    Alignment
    """
    if method not in METHODS:
        raise ConfigError(f"align.method: unknown '{method}'; use one of {', '.join(METHODS)}")
    S_V = np.asarray(S_V, float)
    T_V = np.asarray(T_V, float)
    if method == "none":
        M = np.eye(4)
    else:
        rng = np.random.default_rng(seed)
        X, Y = _sample(S_V, max_points, rng), _sample(T_V, max_points, rng)
        tree_Y = cKDTree(Y)
        M, rms = _similarity_init(X, Y, tree_Y, rank_iters, refine, within)
        if method == "global":
            Mg, rg = _global_init(X, Y, tree_Y, seed)
            if rg < rms:
                M = Mg
        # final polish on all vertices
        M, _ = similarity_icp(S_V, T_V, M, iters=polish_iters)
    return alignment_of(M, method, S_V, S_F, T_V, T_F, target_index)


def alignment_of(M: np.ndarray, method: str, S_V, S_F, T_V, T_F, target_index: SurfaceIndex | None = None) -> Alignment:
    """The :class:`Alignment` of a given similarity ``M (4, 4)``, measured like :func:`align`'s."""
    s = float(np.cbrt(np.linalg.det(M[:3, :3])))
    M = _similarity(s, closest_rotation(M[:3, :3][None] / s)[0], M[:3, 3])
    rmse, fit, rel = symmetric_fit(M, S_V, S_F, T_V, T_F, target_index)
    return Alignment(M, s, rmse, fit, method, rel)


def symmetric_fit(M, S_V, S_F, T_V, T_F, target_index: SurfaceIndex | None = None) -> tuple[float, float, float]:
    """(symmetric RMS of exact point-to-surface distances, fitness, RMS / T's diagonal)."""
    A = S_V @ M[:3, :3].T + M[:3, 3]
    d1 = (target_index or SurfaceIndex(T_V, T_F)).query(A).dist
    d2 = SurfaceIndex(A, S_F).query(T_V).dist
    diag = float(np.linalg.norm(np.ptp(T_V, axis=0)))
    rmse = float(np.sqrt(0.5 * (np.mean(d1 ** 2) + np.mean(d2 ** 2))))
    fit = float(np.mean(np.concatenate([d1, d2]) <= 0.01 * diag))
    return rmse, fit, rmse / diag
