"""Averaging rotations without log or exp (paper §6.3): SO(3) geodesics and the Karcher mean.

A piecewise linear curve Υ = [R_0, …, R_n] of 3×3 matrices has the discrete energy (eq. 20)

    f(Υ) = n Σ_{i=0}^{n-1} ‖R_{i+1} − R_i‖²_F ,

which bounds length(Υ)² = (Σ ‖R_{i+1} − R_i‖_F)² from above, with equality at constant speed.

Geodesic (eq. 21): minimize f(Υ) with R_0 = G_a, R_n = G_b fixed and σmin(R_i) ≥ 1 for the
interior matrices. Because f pulls the matrices inwards, the minimizer lies on SO(3) and, as
the paper observes, reproduces the SO(3) geodesic (SLERP) at t_i = i/n with constant speed.

Weighted Karcher mean (eq. 22): k curves Υ^j from R^j to a common free end R,

    minimize Σ_j w_j f(Υ^j)   s.t.   σmin(R_i^j) ≥ 1 (i = 1…n, R_n^j = R),   R_0^j = R^j ,

so f(Υ^j) ≈ dist(R^j, R)² and R approximates argmin_R Σ_j w_j dist(R, R^j)² (eq. 18).

Both are Algorithm 2 (:func:`bsi_icp.sv.algorithm.algorithm2`) on a
:class:`~bsi_icp.sv.step.StepProblem` with no mesh: x stacks the free 3×3 matrices (row-major
vec, 9 entries each), ``J`` is the identity, the fixed ends are constants of the quadratic,
and every block carries only the lower bound sym(R_bᵀ A_b) ⪰ 1·I (``upper=None``), whose
maximal convex pieces are re-chosen each round by polar decomposition.

The functions return SO(3) matrices: the optimized blocks are projected with
:func:`~bsi_icp.sv.polar.closest_rotation` as a last clean-up only, and the results report how
far the optimized blocks were from SO(3) (``so3_error``, Frobenius distance to the projection).

Degenerate inputs (documented in docs/rotations.md):
- one rotation (or one with non-zero weight): the mean is that rotation, curves are constant;
- rotations with zero weight are dropped; all-zero, negative or non-finite weights: InputError;
- non-rotations (‖RᵀR − I‖ > tol or det ≤ 0): InputError naming the index;
- antipodal pairs (dist = π, where the geodesic and the mean are not unique): InputError.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.spatial.transform import Rotation

from .errors import InputError
from .sv.algorithm import algorithm2
from .sv.polar import closest_rotation
from .sv.step import Bound, Quadratic, StepProblem

#: Rotations closer than this to antipodal (radians from π) are rejected: no unique answer.
ANTIPODAL_TOL = 1e-6
#: Default tolerance of the SO(3) membership check of the inputs, on ‖RᵀR − I‖_F.
SO3_TOL = 1e-6
#: Algorithm 2 settings: the fixed point is approached linearly; a tight ε is cheap here.
MAX_ROUNDS = 300
EPS = 1e-8


# ------------------------------------------------------------------------ SO(3) helpers
def angle(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Geodesic distance on SO(3), the rotation angle of AᵀB in [0, π]; ``(..., 3, 3)`` -> ``(...)``.

    Computed from the rotation vector (not arccos of the trace), accurate near 0 and π.
    """
    A, B = np.asarray(A, float), np.asarray(B, float)
    M = np.einsum("...ca,...cb->...ab", A, B)
    shape = M.shape[:-2]
    return Rotation.from_matrix(M.reshape(-1, 3, 3)).magnitude().reshape(shape)


def slerp(Ga: np.ndarray, Gb: np.ndarray, t: np.ndarray) -> np.ndarray:
    """The SO(3) geodesic Ga exp(t log(Gaᵀ Gb)) at times ``t (k,)``; returns ``(k, 3, 3)``."""
    w = Rotation.from_matrix(Ga.T @ Gb).as_rotvec()
    return Ga @ Rotation.from_rotvec(np.asarray(t, float)[:, None] * w).as_matrix()


def distance_to_geodesic(X: np.ndarray, Ga: np.ndarray, Gb: np.ndarray) -> np.ndarray:
    """Distance from ``X (..., 3, 3)`` to the whole geodesic (great circle) through Ga and Gb.

    With unit quaternions, the geodesic is the great circle in span(qa, qb), and the rotation
    angle to its nearest point is 2 arccos(‖proj_span(q)‖).
    """
    qa, qb = Rotation.from_matrix(np.stack([Ga, Gb])).as_quat()
    e1 = qa
    e2 = qb - (qb @ qa) * qa
    e2 /= np.linalg.norm(e2)
    X = np.asarray(X, float)
    q = Rotation.from_matrix(X.reshape(-1, 3, 3)).as_quat()
    p = np.hypot(q @ e1, q @ e2)
    return (2 * np.arccos(np.clip(p, -1.0, 1.0))).reshape(X.shape[:-2])


def log_linear_blend(rotations: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Alexa's (2002) blend exp(Σ_j w_j log R^j) with the principal log; ``(k,3,3), (k,)`` -> ``(3,3)``."""
    v = Rotation.from_matrix(np.asarray(rotations, float)).as_rotvec()
    return Rotation.from_rotvec(np.asarray(weights, float) @ v).as_matrix()


def discrete_energy(curves: np.ndarray) -> np.ndarray:
    """Eq. (20), f(Υ) = n Σ_i ‖R_{i+1} − R_i‖²_F, of ``curves (..., n+1, 3, 3)`` -> ``(...)``."""
    C = np.asarray(curves, float)
    n = C.shape[-3] - 1
    return n * np.sum((C[..., 1:, :, :] - C[..., :-1, :, :]) ** 2, axis=(-3, -2, -1))


def so3_distance(A: np.ndarray) -> np.ndarray:
    """Frobenius distance of ``A (..., 3, 3)`` to its closest rotation."""
    return np.linalg.norm(A - closest_rotation(A), axis=(-2, -1))


def check_rotations(R: np.ndarray, tol: float = SO3_TOL, what: str = "rotation") -> np.ndarray:
    """``R (k, 3, 3)`` as floats if every matrix is in SO(3) within ``tol``; else InputError."""
    R = np.asarray(R, dtype=float)
    if R.ndim == 2:
        R = R[None]
    if R.ndim != 3 or R.shape[1:] != (3, 3) or len(R) == 0:
        raise InputError(f"{what}s must be a non-empty array of 3×3 matrices, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        bad = int(np.flatnonzero(~np.isfinite(R).all(axis=(1, 2)))[0])
        raise InputError(f"{what} {bad} has non-finite entries")
    err = np.linalg.norm(np.einsum("kca,kcb->kab", R, R) - np.eye(3), axis=(1, 2))
    det = np.linalg.det(R)
    bad = np.flatnonzero((err > tol) | (det <= 0))
    if len(bad):
        b = int(bad[0])
        raise InputError(f"{what} {b} is not in SO(3): ‖RᵀR − I‖_F = {err[b]:.3g}, det = {det[b]:.3g} "
                         f"(tolerance {tol:g}); pass orthonormal matrices with det +1, or project them "
                         "first with bsi_icp.sv.polar.closest_rotation")
    return R


def _solver(solver):
    if isinstance(solver, str):
        from .sv.solvers import get_solver

        return get_solver(solver)
    return solver


# ------------------------------------------------------------------------ the problems
def chain_problem(nodes: np.ndarray, fixed: np.ndarray, n_free: int, weights: np.ndarray) -> StepProblem:
    """StepProblem of Σ_j w_j f(Υ^j) over the free matrices, each with σmin ≥ 1 (lower bound 1).

    ``nodes (k, n+1) int``: node i of curve j is free matrix ``v`` when ``v ≥ 0`` and fixed
    matrix ``fixed[-v-1]`` when ``v < 0``; ``fixed (f, 3, 3)``; ``n_free`` free matrices make
    x (9 n_free,), matrix v at x[9v:9v+9] row-major; ``weights (k,)``.
    Segment (a -> b) contributes n w_j ‖X_b − X_a‖²_F = n w_j ‖M x − r‖² with the fixed ends in r.
    """
    nodes = np.asarray(nodes, dtype=np.int64)
    k, n1 = nodes.shape
    n = n1 - 1
    N = 9 * n_free
    a, b = nodes[:, :-1].ravel(), nodes[:, 1:].ravel()  # segments (k n,)
    seg = np.arange(k * n)
    e = np.arange(9)
    rows, cols, vals = [], [], []
    for ends, sign in ((b, 1.0), (a, -1.0)):
        s = seg[ends >= 0]
        v = ends[ends >= 0]
        rows.append((9 * s[:, None] + e).ravel())
        cols.append((9 * v[:, None] + e).ravel())
        vals.append(np.full(9 * len(s), sign))
    M = sp.csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))),
                      shape=(9 * k * n, N))
    F = np.asarray(fixed, float).reshape(-1, 9)
    const = np.zeros((k * n, 9))
    const[b < 0] += F[-b[b < 0] - 1]
    const[a < 0] -= F[-a[a < 0] - 1]
    w = np.repeat(n * np.asarray(weights, float), 9 * n)
    Q = Quadratic.least_squares(M, -const.ravel(), w)
    lower = Bound(np.arange(n_free), sp.csr_matrix((n_free, N)), np.ones(n_free))
    return StepProblem(P=sp.csc_matrix(Q.P), q=Q.q, c=Q.c, J=sp.identity(N, format="csr"), d=3,
                       lower=lower, weights=np.ones(n_free),
                       names={"R": slice(0, N)})


def _run(problem: StepProblem, x0: np.ndarray, solver, max_rounds: int, eps: float):
    def make_round(R):
        return problem if R is None else problem.with_round(R=R)

    return algorithm2(make_round, x0, _solver(solver), max_rounds=max_rounds, eps=eps, ftol=0.0)


# ------------------------------------------------------------------------ geodesics
@dataclass
class GeodesicResult:
    """A discrete geodesic: ``curve (n+1, 3, 3)`` as optimized (ends exact), ``rotations`` its
    closest rotations, ``t (n+1,)``, ``energy`` = f(curve) (eq. 20), ``so3_error`` = max
    Frobenius distance of an interior matrix to SO(3) before the clean-up projection, and the
    Algorithm 2 ``rounds`` and ``converged`` flag."""

    curve: np.ndarray
    rotations: np.ndarray
    t: np.ndarray
    energy: float
    so3_error: float
    rounds: int
    converged: bool
    history: list = field(default_factory=list)


def _check_n(n) -> int:
    if int(n) != n or n < 1:
        raise InputError(f"the number of segments n must be an integer ≥ 1, got {n!r}")
    return int(n)


def geodesic(Ga: np.ndarray, Gb: np.ndarray, n: int, *, solver="clarabel",
             max_rounds: int = MAX_ROUNDS, eps: float = EPS) -> GeodesicResult:
    """Discrete SO(3) geodesic from ``Ga`` to ``Gb`` with ``n`` segments (paper eq. 21):

        minimize  f(Υ) = n Σ_{i=0}^{n-1} ‖R_{i+1} − R_i‖²_F
        over      R_1, …, R_{n-1}  (3×3),   R_0 = Ga, R_n = Gb,
        s.t.      σmin(R_i) ≥ 1,

    by Algorithm 2. The minimizer lies on SO(3) and matches the geodesic Ga exp(t log(GaᵀGb))
    at t_i = i/n with constant speed.

    Parameters
    ----------
    Ga, Gb : ndarray, shape (3, 3)
        The end rotations (in SO(3) within ``SO3_TOL``, not antipodal).
    n : int
        Number of segments, ≥ 1.
    solver : str or object
        A backend name for :func:`bsi_icp.sv.solvers.get_solver`, or an object with
        ``solve(problem, warm=None)``.
    max_rounds : int
        Most Algorithm 2 rounds.
    eps : float
        Algorithm 2 stops when no matrix changes by more than this (Frobenius).

    Returns
    -------
    GeodesicResult
        ``curve (n+1, 3, 3)`` as optimized, ``rotations (n+1, 3, 3)`` its closest rotations,
        ``t (n+1,)``, the energy f, ``so3_error`` and the rounds taken.

    Raises
    ------
    InputError
        Non-rotations, n < 1, or antipodal ends (dist > π − ANTIPODAL_TOL).

    Notes
    -----
    Algorithm 2 starts from the linear interpolant R_i = (1 − t_i) Ga + t_i Gb. Its polar
    factors lie on the geodesic (for Ga = I they rotate about the axis of Gb), so every first
    round is feasible and phase I is never needed; near dist = π the interpolant is nearly
    singular but its polar factor is still the right one. Exactly antipodal ends
    (dist > π − ANTIPODAL_TOL) have no unique geodesic and raise InputError.
    """
    n = _check_n(n)
    G = check_rotations(np.stack([np.asarray(Ga, float), np.asarray(Gb, float)]), what="end rotation")
    theta = float(angle(G[0], G[1]))
    if theta > np.pi - ANTIPODAL_TOL:
        raise InputError(f"the end rotations are antipodal (dist = {theta:.9f} ≈ π): the geodesic is "
                         "not unique; pick a mid rotation and join two geodesics")
    t = np.arange(n + 1) / n
    lin = (1 - t)[:, None, None] * G[0] + t[:, None, None] * G[1]
    if n == 1:
        return GeodesicResult(G.copy(), G.copy(), t, float(discrete_energy(G)), 0.0, 0, True)
    nodes = np.r_[-1, np.arange(n - 1), -2][None]
    prob = chain_problem(nodes, G, n - 1, np.ones(1))
    res = _run(prob, lin[1:-1].ravel(), solver, max_rounds, eps)
    curve = lin.copy()
    curve[1:-1] = res.x.reshape(-1, 3, 3)
    rot = curve.copy()
    rot[1:-1] = closest_rotation(curve[1:-1])
    return GeodesicResult(curve, rot, t, float(discrete_energy(curve)),
                          float(np.max(so3_distance(curve[1:-1]))), len(res.history),
                          res.converged, res.history)


# ------------------------------------------------------------------------ Karcher mean
@dataclass
class KarcherResult:
    """Approximate weighted Karcher mean: ``mean (3, 3)`` in SO(3), ``raw_mean`` the optimized
    matrix, ``so3_error`` the max Frobenius distance to SO(3) of any optimized matrix (mean and
    curve interiors), ``energy`` Σ_j w_j f(Υ^j) (eq. 22a, weights normalized to sum 1),
    ``curves (k, n+1, 3, 3)`` from R^j to the mean (kept inputs only), ``weights (k,)`` the
    normalized kept weights, ``kept (k,)`` their indices in the input, ``radius`` the largest
    dist(mean, R^j): when it is < π/2 the inputs lie in a ball of diameter < π around the mean
    and the Karcher mean is unique (``unique``), ``rounds`` of Algorithm 2 (n = 1, initial
    geodesics, joint problem)."""

    mean: np.ndarray
    raw_mean: np.ndarray
    so3_error: float
    energy: float
    curves: np.ndarray
    weights: np.ndarray
    kept: np.ndarray
    radius: float
    rounds: tuple
    converged: bool

    @property
    def unique(self) -> bool:
        return self.radius < np.pi / 2


def _check_weights(weights, k: int) -> np.ndarray:
    if weights is None:
        return np.full(k, 1.0 / k)
    w = np.asarray(weights, dtype=float).ravel()
    if w.shape != (k,):
        raise InputError(f"got {w.size} weights for {k} rotations; give one weight per rotation")
    if not np.all(np.isfinite(w)) or np.any(w < 0):
        bad = int(np.flatnonzero(~np.isfinite(w) | (w < 0))[0])
        raise InputError(f"weight {bad} is {w[bad]!r}; weights must be finite and non-negative")
    if w.sum() <= 0:
        raise InputError("all weights are zero; give at least one positive weight")
    return w / w.sum()


def antipodal_pair(R: np.ndarray) -> tuple[int, int] | None:
    """The most distant pair (i, j) of ``R (k, 3, 3)`` when it is antipodal (dist > π − ANTIPODAL_TOL)."""
    d = angle(R[:, None], R[None, :])
    i, j = np.unravel_index(np.argmax(d), d.shape)
    return (int(min(i, j)), int(max(i, j))) if d[i, j] > np.pi - ANTIPODAL_TOL else None


def _check_not_antipodal(R: np.ndarray, kept: np.ndarray) -> None:
    pair = antipodal_pair(R)
    if pair is not None:
        i, j = kept[pair[0]], kept[pair[1]]
        raise InputError(f"rotations {i} and {j} are antipodal (dist ≈ π): their Karcher mean is not "
                         "unique; the mean is defined for rotations within a ball of diameter < π")


def karcher_mean(rotations: np.ndarray, weights: np.ndarray | None = None, n: int = 8, *,
                 solver="clarabel", max_rounds: int = MAX_ROUNDS, eps: float = EPS,
                 tol: float = SO3_TOL) -> KarcherResult:
    """Approximate weighted Karcher mean of rotations R^1 … R^k (paper eq. 22):

        minimize  Σ_j w_j f(Υ^j),   f(Υ) = n Σ_i ‖R_{i+1} − R_i‖²_F,
        over      the mean R and the interior matrices of k curves Υ^j = [R^j, …, R],
        s.t.      σmin ≥ 1 for every free matrix,

    so that f(Υ^j) ≈ dist(R^j, R)² and R ≈ argmin_R Σ_j w_j dist(R, R^j)² (eq. 18).

    Parameters
    ----------
    rotations : ndarray, shape (k, 3, 3)
        The rotations, each in SO(3) within ``tol``.
    weights : ndarray, shape (k,), optional
        Non-negative weights, normalized to sum to one (None: equal); rotations with zero
        weight are dropped.
    n : int
        Segments per curve, ≥ 1; the error to the Riemannian mean falls as about 1/n².
    solver : str or object
        A backend name for :func:`bsi_icp.sv.solvers.get_solver`, or an object with
        ``solve(problem, warm=None)``.
    max_rounds, eps : int, float
        Algorithm 2's round limit and its stopping threshold on the change of a matrix.
    tol : float
        SO(3) membership tolerance of the inputs, on ‖RᵀR − I‖_F.

    Returns
    -------
    KarcherResult
        ``mean (3, 3)`` in SO(3), ``raw_mean (3, 3)``, ``curves (k', n+1, 3, 3)`` and
        ``weights (k',)`` of the k' kept rotations, ``kept (k',)`` their input indices, the
        energy, ``so3_error``, ``radius`` (max dist(mean, R^j); ``unique`` when < π/2) and the
        rounds of each stage.

    Raises
    ------
    InputError
        Non-rotations, negative, non-finite or all-zero weights, or an antipodal pair.

    Notes
    -----
    Initialization as in the paper: (22) with n = 1 from the Euclidean centroid
    Σ w_j R^j, then each geodesic R^j -> R by (21) with n segments from its linear interpolant
    (all k at once, R fixed), then (22) jointly. Returns SO(3) matrices (see KarcherResult).
    """
    n = _check_n(n)
    R_in = check_rotations(rotations, tol=tol)
    w_all = _check_weights(weights, len(R_in))
    kept = np.flatnonzero(w_all > 0)
    R, w = R_in[kept], w_all[kept]
    k = len(R)
    if k > 1:
        _check_not_antipodal(R, kept)
    if k == 1:
        curves = np.broadcast_to(R[0], (1, n + 1, 3, 3)).copy()
        return KarcherResult(R[0].copy(), R[0].copy(), 0.0, 0.0, curves, w, kept, 0.0, (0, 0, 0), True)
    fixed = np.concatenate([R, np.zeros((1, 3, 3))])  # fixed[k] is the mean when it is held fixed

    # step 1: n = 1, only the mean is free
    one = chain_problem(np.c_[-(np.arange(k) + 1), np.zeros(k, int)], R, 1, w)
    r1 = _run(one, np.einsum("j,jab->ab", w, R).ravel(), solver, max_rounds, eps)
    raw = r1.x.reshape(3, 3)
    rounds = [len(r1.history), 0, 0]
    conv = r1.converged
    t = np.arange(n + 1) / n
    if n == 1:
        curves = np.stack([R, np.broadcast_to(raw, R.shape)], axis=1)
    else:
        # step 2: the k geodesics R^j -> R with R fixed (eq. 21), one problem
        interior = np.arange(k * (n - 1)).reshape(k, n - 1)
        nodes = np.c_[-(np.arange(k) + 1), interior, np.full(k, -(k + 1))]
        fixed[k] = closest_rotation(raw)
        lin = (1 - t)[None, :, None, None] * R[:, None] + t[None, :, None, None] * fixed[k]
        r2 = _run(chain_problem(nodes, fixed, k * (n - 1), w), lin[:, 1:-1].ravel(), solver,
                  max_rounds, eps)
        # step 3: (22), the mean free again (variable 0), interiors after it
        nodes = np.c_[-(np.arange(k) + 1), interior + 1, np.zeros(k, int)]
        x0 = np.r_[fixed[k].ravel(), r2.x]
        r3 = _run(chain_problem(nodes, R, 1 + k * (n - 1), w), x0, solver, max_rounds, eps)
        raw = r3.x[:9].reshape(3, 3)
        curves = np.concatenate([R[:, None], r3.x[9:].reshape(k, n - 1, 3, 3),
                                 np.broadcast_to(raw, (k, 1, 3, 3))], axis=1)
        rounds[1:] = len(r2.history), len(r3.history)
        conv = r3.converged
    mean = closest_rotation(raw)
    so3 = float(np.max(so3_distance(curves[:, 1:].reshape(-1, 3, 3))))
    energy = float(w @ discrete_energy(curves))
    return KarcherResult(mean, raw, so3, energy, curves, w, kept, float(np.max(angle(mean, R))),
                         tuple(rounds), conv)


# ------------------------------------------------------------------------ Figure 11 grid, reference mean
def default_corners() -> np.ndarray:
    """Four corners [top-left, top-right, bottom-left, bottom-right]: a tilted box T, Rz(100°)T,
    Ry(80°)T and Rz(100°)Ry(80°)T, so the top border is an in-plane (world z) rotation."""
    T = Rotation.from_euler("xyz", [35, -20, 10], degrees=True).as_matrix()
    Rz = Rotation.from_euler("z", 100, degrees=True).as_matrix()
    Ry = Rotation.from_euler("y", 80, degrees=True).as_matrix()
    return np.stack([T, Rz @ T, Ry @ T, Rz @ Ry @ T])


def bilinear_weights(size: int) -> np.ndarray:
    """Weights ``(size, size, 4)`` of the corners at grid cell (row r, column c)."""
    u = np.linspace(0, 1, size)
    U, V = np.meshgrid(u, u)  # U across the columns, V down the rows
    return np.stack([(1 - U) * (1 - V), U * (1 - V), (1 - U) * V, U * V], axis=-1)


def grid_means(corners: np.ndarray, size: int, n: int, solver="clarabel") -> tuple[np.ndarray, np.ndarray]:
    """Ours and Alexa's blends of ``corners (4,3,3)`` on the bilinear grid, each ``(size, size, 3, 3)``."""
    W = bilinear_weights(size)
    ours = np.empty((size, size, 3, 3))
    alexa = np.empty_like(ours)
    for r in range(size):
        for c in range(size):
            ours[r, c] = karcher_mean(corners, W[r, c], n, solver=solver).mean
            alexa[r, c] = log_linear_blend(corners, W[r, c])
    return ours, alexa


def border_errors(corners: np.ndarray, ours: np.ndarray, alexa: np.ndarray) -> dict:
    """Per border of the grid, how far ours and Alexa's blends are from the SO(3) geodesic
    between its two corners: ``{name: (ours_slerp, alexa_slerp, ours_off, alexa_off)}`` in
    radians, the max angle to SLERP at the cell's parameter and the max distance to the
    geodesic curve itself (the off-path deviation the paper's blow-up shows)."""
    size = ours.shape[0]
    t = np.linspace(0, 1, size)
    border = {"top": (0, 1, (0, slice(None))), "bottom": (2, 3, (-1, slice(None))),
              "left": (0, 2, (slice(None), 0)), "right": (1, 3, (slice(None), -1))}
    out = {}
    for name, (a, b, sl) in border.items():
        g = slerp(corners[a], corners[b], t)
        off = [float(np.max(distance_to_geodesic(X[sl], corners[a], corners[b]))) for X in (ours, alexa)]
        out[name] = (float(np.max(angle(ours[sl], g))), float(np.max(angle(alexa[sl], g))), *off)
    return out


def riemannian_karcher_mean(R: np.ndarray, w: np.ndarray, iters: int = 2000) -> np.ndarray:
    """Reference for the docs: M <- M exp(Σ_j w_j log(Mᵀ R^j)) until the step is < 1e-14."""
    w = np.asarray(w, float) / np.sum(w)
    M = R[int(np.argmax(w))].copy()
    for _ in range(iters):
        g = w @ Rotation.from_matrix(np.einsum("ba,kbc->kac", M, R)).as_rotvec()
        M = M @ Rotation.from_rotvec(g).as_matrix()
        if np.linalg.norm(g) < 1e-14:
            break
    return M


def random_ball(rng, k: int, radius: float) -> np.ndarray:
    """``k`` rotations ``(k, 3, 3)`` uniform in a geodesic ball of ``radius`` about a random centre."""
    v = rng.normal(size=(k, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    r = radius * rng.uniform(0, 1, size=k) ** (1 / 3)
    return Rotation.random(random_state=rng).as_matrix() @ Rotation.from_rotvec(v * r[:, None]).as_matrix()
