"""Bidirectional, HKS-weighted correspondences between Φ(S) and T, as a quadratic in the cage.

Per ICP iteration (paper eq. 16):

    f_fit² = Σ_p w_p ‖p − p'‖² + Σ_q w_q ‖q − q'‖² + λ_L Σ_l ‖s_l − t_l‖²

* p = Φ(S) vertex i = (W U)_i, p' its exact closest point on T (fixed this iteration);
* q a vertex of T, q' = Σ_k β_k Φ(S)[f_k] its closest point on the deformed triangle f, with
  β fixed this iteration so q' = Σ_k β_k (W U)_{f_k} stays linear in U;
* landmarks: source vertex s_l = (W U)_{s_l} to a fixed target point t_l, weighted by
  λ_L · decay^n · ω_l (ω_l the landmark's relative weight, ``Landmarks.weight``). With
  ``landmark_trim`` (the automatic landmarks), from iteration ``landmark_trim_from`` on a
  landmark whose residual ‖s_l − t_l‖ exceeds both ``landmark_trim`` × the median residual
  and ``landmark_trim_floor`` is left out of that iteration: a bounded map that has followed
  the landmarks with all its freedom cannot reach the inconsistent ones.

Weights: w = exp(−‖h(x) − h(x')‖² / σ²) with h the scale-normalized HKS (hks.py), h(x') interpolated
barycentrically, σ the median of ‖h(x) − h(x')‖ over the pairs of that direction. Optional
rejection: distance > ``reject_distance`` × median distance, or angle between the normals
> ``max_angle`` degrees. ``normalize`` divides each direction's weights by its pair count
(so f_fit² is a mean, independent of the vertex counts); eq. 16 itself is the plain sum.

The quadratic over x = U.ravel() (row-major U (n_cage, 3)) is Quadratic.least_squares(M ⊗ I₃, r, w)
with the rows of M: W[i] (forward), Σ_k β_k W[f_k] (backward), W[s_l] (landmarks).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import scipy.sparse as sp

from ..errors import ConfigError, InputError, read_text
from ..mesh.closest import SurfaceIndex, mesh_normals
from ..mesh.pointfiles import data_lines
from ..sv.step import Quadratic


# ------------------------------------------------------------------------------ landmarks
@dataclass
class Landmarks:
    """``source (L,)`` source vertex ids, ``target (L, 3)`` target points, ``target_vertex (L,)``
    (−1 where the file gave coordinates) and ``weight (L,)``, each pair's weight relative to
    ``landmark_weight`` (None: all 1, as for a file)."""

    source: np.ndarray
    target: np.ndarray
    target_vertex: np.ndarray
    weight: np.ndarray | None = None

    def __len__(self):
        return len(self.source)


def load_landmarks(path, n_source: int, T_V: np.ndarray) -> Landmarks:
    """Read ``source_vertex target_vertex`` or ``source_vertex x y z`` per line (0-based,
    '#' comments and blank lines skipped). Bad lines raise InputError naming file:line."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: landmark file not found")
    src, tv, pts = [], [], []
    for _, where, tok in data_lines(path, read_text(path, "landmark file")):
        if len(tok) not in (2, 4):
            raise InputError(f"{where}: expected 'source_vertex target_vertex' or "
                             f"'source_vertex x y z', got {len(tok)} fields")
        try:
            s = int(tok[0])
        except ValueError:
            raise InputError(f"{where}: source vertex '{tok[0]}' is not an integer") from None
        if not 0 <= s < n_source:
            raise InputError(f"{where}: source vertex {s} is outside 0..{n_source - 1}")
        if len(tok) == 2:
            try:
                t = int(tok[1])
            except ValueError:
                raise InputError(f"{where}: target vertex '{tok[1]}' is not an integer") from None
            if not 0 <= t < len(T_V):
                raise InputError(f"{where}: target vertex {t} is outside 0..{len(T_V) - 1}")
            src.append(s), tv.append(t), pts.append(T_V[t])
        else:
            try:
                xyz = [float(v) for v in tok[1:]]
            except ValueError:
                raise InputError(f"{where}: target point '{' '.join(tok[1:])}' is not 3 numbers") from None
            if not np.all(np.isfinite(xyz)):
                raise InputError(f"{where}: target point has NaN or infinite coordinates")
            src.append(s), tv.append(-1), pts.append(xyz)
    if not src:
        raise InputError(f"{path}: no landmarks in the file")
    return Landmarks(np.array(src, np.int64), np.array(pts, float).reshape(-1, 3), np.array(tv, np.int64))


# -------------------------------------------------------------------------------- options
@dataclass
class CorrespondenceOptions:
    """Knobs of one matching step (see the module docstring)."""

    forward: bool = True             # p ∈ Φ(S) -> T
    backward: bool = True            # q ∈ T -> Φ(S)
    hks_weights: bool = True
    reject_distance: float | None = 3.0   # × median distance; None: keep all
    max_angle: float | None = 90.0   # degrees between normals; None: no test
    normalize: bool = False          # divide weights by the pair count of each direction
    landmarks: Landmarks | None = None
    landmark_weight: float = 1.0     # weight of each landmark pair at iteration 0
    landmark_decay: float = 1.0      # weight at iteration n: landmark_weight · decay^n
    landmark_trim: float | None = None   # × median landmark residual; None: keep all
    landmark_trim_from: int = 3      # the first iteration the trim applies to
    landmark_trim_floor: float = 0.0   # residuals up to this distance are always kept

    def __post_init__(self):
        if not (self.forward or self.backward):
            raise ConfigError("correspondences: forward and backward cannot both be off")
        if self.reject_distance is not None and not self.reject_distance > 0:
            raise ConfigError(f"correspondences.reject_distance must be > 0, got {self.reject_distance}")
        if self.max_angle is not None and not 0 < self.max_angle <= 180:
            raise ConfigError(f"correspondences.max_angle must be in (0, 180], got {self.max_angle}")
        if self.landmark_weight < 0 or not 0 < self.landmark_decay <= 1:
            raise ConfigError("correspondences: landmark_weight must be >= 0 and landmark_decay in (0, 1]")
        if self.landmark_trim is not None and not self.landmark_trim > 1:
            raise ConfigError(f"correspondences.landmark_trim must be > 1, got {self.landmark_trim}")


# -------------------------------------------------------------------------------- result
@dataclass
class Correspondences:
    """One iteration's pairs. Forward: source vertex ``fwd_src (a,)`` -> target point
    ``fwd_pts (a, 3)``; backward: target point ``bwd_pts (b, 3)`` (vertices ``bwd_tgt``) ->
    ``Σ_k bwd_bary[:, k] Φ(S)[bwd_corners[:, k]]``; landmarks ``lm_src`` -> ``lm_pts``.
    Weights ``*_w``; ``stats`` for the history."""

    fwd_src: np.ndarray
    fwd_pts: np.ndarray
    fwd_w: np.ndarray
    bwd_tgt: np.ndarray
    bwd_pts: np.ndarray
    bwd_corners: np.ndarray
    bwd_bary: np.ndarray
    bwd_w: np.ndarray
    lm_src: np.ndarray
    lm_pts: np.ndarray
    lm_w: np.ndarray
    stats: dict = field(default_factory=dict)
    # the closest triangle of every query point, before rejection (None: a point cloud): the
    # next iteration's searches start from them
    fwd_face: np.ndarray | None = None
    bwd_face: np.ndarray | None = None

    def rows(self, W: sp.spmatrix) -> tuple[sp.csr_matrix, np.ndarray, np.ndarray]:
        """``M (r, n_cage)``, targets ``(r, 3)``, weights ``(r,)`` with residuals M U − targets.

        M = P W, with P ``(r, n_S)`` the pairs' source points in the source's vertices: one 1 per
        forward and landmark row, the three barycentrics per backward row."""
        W = sp.csr_matrix(W)
        nf, nb, nl = len(self.fwd_src), len(self.bwd_tgt), len(self.lm_src)
        per_row = np.concatenate([np.ones(nf, np.int64), np.full(nb, 3, np.int64), np.ones(nl, np.int64)])
        data = np.concatenate([np.ones(nf), np.reshape(self.bwd_bary, -1), np.ones(nl)])
        cols = np.concatenate([self.fwd_src, np.reshape(self.bwd_corners, -1), self.lm_src]).astype(np.int64)
        P = sp.csr_matrix((data, cols, np.concatenate([[0], np.cumsum(per_row)])), shape=(nf + nb + nl, W.shape[0]))
        R = np.concatenate([self.fwd_pts, self.bwd_pts, self.lm_pts]).reshape(-1, 3)
        w = np.concatenate([self.fwd_w, self.bwd_w, self.lm_w])
        return (P @ W).tocsr(), R, w

    def quadratic(self, W: sp.spmatrix) -> Quadratic:
        """f_fit² as a Quadratic over U.ravel() (3 n_cage unknowns, row-major U)."""
        M, R, w = self.rows(W)
        # the same weight for x, y and z: P = 2 (MᵀWM) ⊗ I₃ and q = −2 vec(MᵀWR), formed on the
        # n_cage scale (the 3×-larger M ⊗ I₃ product is a visible part of a registration)
        WM = sp.diags(w) @ M
        MtWM = sp.csr_matrix(M.T @ WM)
        return Quadratic(sp.kron(2.0 * MtWM, sp.identity(3), format="csr"), -2.0 * (WM.T @ R).ravel(),
                         float(np.sum(w * np.sum(R * R, axis=1))))

    def energy(self, deformed_V: np.ndarray) -> float:
        """f_fit² at deformed source vertices ``(n_S, 3)`` (the pairs held fixed)."""
        P = np.asarray(deformed_V, float)
        e = np.sum(self.fwd_w * np.sum((P[self.fwd_src] - self.fwd_pts) ** 2, axis=1))
        if len(self.bwd_tgt):
            Q = np.einsum("bk,bkd->bd", self.bwd_bary, P[self.bwd_corners])
            e += np.sum(self.bwd_w * np.sum((Q - self.bwd_pts) ** 2, axis=1))
        e += np.sum(self.lm_w * np.sum((P[self.lm_src] - self.lm_pts) ** 2, axis=1))
        return float(e)


def target_index(T_V: np.ndarray, T_F: np.ndarray | None) -> SurfaceIndex:
    """The target's closest-point structure; build it once per registration."""
    return SurfaceIndex(T_V, T_F)


def hks_weights(h: np.ndarray, h_match: np.ndarray) -> np.ndarray:
    """w = exp(−‖h − h'‖² / σ²), σ = median ‖h − h'‖ (all ones when every pair matches)."""
    d = np.linalg.norm(h - h_match, axis=1)
    sigma = np.median(d) if len(d) else 0.0
    if not sigma > 0:
        return np.ones(len(d))
    return np.exp(-(d / sigma) ** 2)


def _keep(dist, cosang, opts):
    keep = np.ones(len(dist), bool)
    rej_d = rej_a = 0
    if opts.reject_distance is not None and len(dist):
        far = dist > opts.reject_distance * np.median(dist)
        rej_d = int(far.sum())
        keep &= ~far
    if opts.max_angle is not None and cosang is not None:
        bad = cosang < np.cos(np.radians(opts.max_angle)) - 1e-12
        rej_a = int((bad & keep).sum())
        keep &= ~bad
    return keep, rej_d, rej_a


def landmark_kept(P: np.ndarray, lm: Landmarks, trim: float, floor: float = 0.0) -> np.ndarray:
    """``(L,)`` bool: the landmarks whose residual ‖P[s_l] − t_l‖ is at most ``trim`` times
    the median residual or at most ``floor``, for the deformed source ``P (n_S, 3)``."""
    r = np.linalg.norm(P[lm.source] - lm.target, axis=1)
    return r <= max(trim * np.median(r), floor)


def correspondences(deformed_V: np.ndarray, S_F: np.ndarray, T_V: np.ndarray, T_F: np.ndarray | None,
                    T_scene: SurfaceIndex | None = None, hks_S: np.ndarray | None = None,
                    hks_T: np.ndarray | None = None, options: CorrespondenceOptions | None = None,
                    iteration: int = 0, source_index: SurfaceIndex | None = None,
                    previous: Correspondences | None = None) -> Correspondences:
    """Match the deformed source ``deformed_V (n_S, 3)`` (faces ``S_F``) and the target
    (``T_V``, ``T_F``, its ``T_scene`` from ``target_index``) both ways; see the module doc.
    ``source_index``: the deformed source's index (``SurfaceIndex(deformed_V, S_F)``, or an
    earlier one ``.moved(deformed_V)``), built here if not given. ``previous``: the last
    matching of the same surfaces, whose closest triangles bound the new searches from the
    start (the same pairs, found sooner: 23 % less query time with the traversal of mesh.bvh
    on the human pair's runs)."""
    opts = options or CorrespondenceOptions()
    P = np.asarray(deformed_V, float)
    T_V = np.asarray(T_V, float)
    T_scene = T_scene or target_index(T_V, T_F)
    use_hks = opts.hks_weights and hks_S is not None and hks_T is not None
    fS, nS = mesh_normals(P, S_F)   # the deformed source's face and vertex normals, from one cross product
    st = {}
    empty3 = np.zeros((0, 3))
    ei = np.zeros(0, np.int64)

    fwd = (ei, empty3, np.zeros(0))
    fwd_face = bwd_face = None
    dists = []
    if opts.forward:
        c = T_scene.query(P, hint=None if previous is None else previous.fwd_face)
        fwd_face = None if T_scene.is_point_cloud else c.face
        if T_scene.is_point_cloud:
            nT = T_scene.vertex_normals[c.corners[:, 0]]
            cos = np.abs(np.einsum("ij,ij->i", nS, nT))  # point-cloud normals are unoriented
        else:
            cos = np.einsum("ij,ij->i", nS, T_scene.face_normals[c.face])
        keep, rd, ra = _keep(c.dist, cos, opts)
        w = hks_weights(hks_S, c.interpolate(hks_T)) if use_hks else np.ones(len(P))
        idx = np.flatnonzero(keep)
        w = w[keep] / (len(idx) if opts.normalize and len(idx) else 1.0)
        fwd = (idx, c.points[keep], w)
        dists.append(c.dist[keep])
        st.update(forward_pairs=int(len(idx)), forward_rejected_distance=rd, forward_rejected_angle=ra)

    bwd = (ei, empty3, np.zeros((0, 3), np.int64), empty3, np.zeros(0))
    if opts.backward:
        c = (source_index or SurfaceIndex(P, S_F)).query(T_V, hint=None if previous is None else previous.bwd_face)
        bwd_face = c.face
        nT = T_scene.vertex_normals  # T_scene indexes T (target_index): its normals, computed once
        if T_F is None or len(T_F) == 0:
            cos = np.abs(np.einsum("ij,ij->i", nT, fS[c.face]))
        else:
            cos = np.einsum("ij,ij->i", nT, fS[c.face])
        keep, rd, ra = _keep(c.dist, cos, opts)
        w = hks_weights(hks_T, c.interpolate(hks_S)) if use_hks else np.ones(len(T_V))
        idx = np.flatnonzero(keep)
        w = w[keep] / (len(idx) if opts.normalize and len(idx) else 1.0)
        bwd = (idx, T_V[keep], c.corners[keep], c.bary[keep], w)
        dists.append(c.dist[keep])
        st.update(backward_pairs=int(len(idx)), backward_rejected_distance=rd, backward_rejected_angle=ra)

    lm = opts.landmarks
    if lm is not None and len(lm) and opts.landmark_weight > 0:
        lw = opts.landmark_weight * opts.landmark_decay ** iteration
        src, tgt = lm.source, lm.target
        wl = np.ones(len(src)) if lm.weight is None else lm.weight
        if opts.landmark_trim is not None and iteration >= opts.landmark_trim_from:
            keep = landmark_kept(P, lm, opts.landmark_trim, opts.landmark_trim_floor)
            src, tgt, wl = src[keep], tgt[keep], wl[keep]
            st["landmarks_trimmed"] = int(len(lm) - len(src))
        lm_t = (src, tgt, lw * wl)
    else:
        lm_t = (ei, empty3, np.zeros(0))
    d = np.concatenate(dists) if dists else np.zeros(0)
    st.update(pairs=int(len(d)), landmarks=int(len(lm_t[0])), landmark_weight=float(lm_t[2][0]) if len(lm_t[0]) else 0.0,
              mean_distance=float(d.mean()) if len(d) else 0.0,
              rms_distance=float(np.sqrt(np.mean(d ** 2))) if len(d) else 0.0)
    return Correspondences(*fwd, *bwd, *lm_t, stats=st, fwd_face=fwd_face, bwd_face=bwd_face)
