"""Where the interior point starts, and the iterate it can hand to a later solve.

A cold start takes the slacks M_i(d) at the reference point, raised into the cones' interior,
with duals on the central path (:func:`cold_start`). A start from an earlier solve's iterate
(:func:`state_start`) keeps the S and Y of the blocks that solve held and centres the new ones:
the active-set backend's second relaxation of a round starts there instead of at the first
relaxation's minimizer, on the cone boundary.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.optimize import lsq_linear

from ..step import StepProblem
from .base import WarmStart


def lower_rotations(problem: StepProblem) -> np.ndarray | None:
    """The rotations R_j of ``problem``'s lower blocks (k, 3, 3), None without lower blocks;
    results carry them in ``warm.R`` for :func:`mean_turn` in the next round."""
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


def lifted(M: np.ndarray, floor: float, lmin: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(S, S⁻¹) for blocks ``M (k, p, p)`` with each block's eigenvalues raised by
    max(0, floor − λmin) (``lmin``: the blocks' least eigenvalues, computed if not given); both
    exactly symmetric, as the iteration's updates keep them."""
    if lmin is None:
        lmin = np.linalg.eigvalsh(M)[:, 0]
    S = _sym(M + np.maximum(0.0, floor - lmin)[:, None, None] * np.eye(M.shape[-1]))
    return S, _sym(np.linalg.inv(S))


@dataclass
class Iterate:
    """A point of the interior point in the solve's own scale (objective divided by ``mag``):
    ``d (N,)`` = x − x_ref, per group the primal slacks ``S`` and duals ``Y`` (lists of
    (k_g, p_g, p_g), one per :class:`.ipm_blocks.LMIGroup`), and the linear rows' slacks
    ``s_in`` and duals ``y_in`` (r,)."""

    d: np.ndarray
    S: list
    Y: list
    s_in: np.ndarray
    y_in: np.ndarray


@dataclass
class InteriorState:
    """An interior iterate handed from one solve to a later solve of the same problem on more
    blocks (``WarmStart.state``), in the problem's own objective scale.

    ``x (N,)``; ``mu`` the duality measure; ``blocks``: for each kind ("upper", "lower") the
    blocks' numbers (sorted), S and Y, ``(idx (k,), S (k, p, p), Y (k, p, p))``; ``s_in``,
    ``y_in (r,)`` the linear rows' slacks and duals.
    """

    x: np.ndarray
    mu: float
    blocks: dict = field(default_factory=dict)
    s_in: np.ndarray = field(default_factory=lambda: np.zeros(0))
    y_in: np.ndarray = field(default_factory=lambda: np.zeros(0))


def record_state(groups: list, x: np.ndarray, it: Iterate, mu: float, mag: float) -> InteriorState:
    """The iterate ``it`` at x as an :class:`InteriorState`: duals and μ in the problem's own
    objective scale (the solve divides it by ``mag``)."""
    blocks = {}
    for g, s, y in zip(groups, it.S, it.Y):
        order = np.argsort(g.idx, kind="stable")
        blocks[g.kind] = (g.idx[order], s[order], y[order] * mag)
    return InteriorState(x=x.copy(), mu=mu * mag, blocks=blocks, s_in=it.s_in.copy(), y_in=it.y_in * mag)


def state_start(state: InteriorState, groups: list, d: np.ndarray, free: np.ndarray, x_ref: np.ndarray,
                mag: float, Ain: sp.csr_matrix | None, hin: np.ndarray) -> Iterate:
    """The start at ``state`` (:func:`record_state`), an iterate of an earlier solve of the same
    problem on fewer blocks (the previous relaxation of an active-set round).

    The blocks it holds keep their S and Y; a new block starts at its slack M_i(d) at that
    iterate, with eigenvalues raised to √μ, and Y_i = μ S_i⁻¹ (central); the linear rows keep
    theirs when their number is the same. ``d (N,)`` holds the fixed unknowns' values, ``free``
    the others' indices; ``hin (r,)`` = bin − Ain x_ref.
    """
    d = d.copy()
    d[free] = (np.asarray(state.x, dtype=float) - x_ref)[free]
    mu = float(state.mu) / mag
    floor = np.sqrt(mu)
    S, Y = [], []
    for g in groups:
        Sg = g.M(d)
        Yg = np.empty_like(Sg)
        new = np.ones(g.k, dtype=bool)
        kept = state.blocks.get(g.kind)
        if kept is not None and len(kept[0]):
            idx, Sk, Yk = kept
            pos = np.minimum(np.searchsorted(idx, g.idx), len(idx) - 1)
            hit = idx[pos] == g.idx
            Sg[hit], Yg[hit] = Sk[pos[hit]], Yk[pos[hit]] / mag
            new = ~hit
        if new.any():
            Sn, Sinv = lifted(Sg[new], floor)
            Sg[new], Yg[new] = Sn, mu * Sinv
        S.append(Sg), Y.append(Yg)
    if Ain is None:
        return Iterate(d, S, Y, np.zeros(0), np.zeros(0))
    if state.s_in is not None and len(state.s_in) == len(hin):
        return Iterate(d, S, Y, np.array(state.s_in, dtype=float), np.asarray(state.y_in, dtype=float) / mag)
    s_in = np.maximum(hin - Ain @ d, floor)
    return Iterate(d, S, Y, s_in, mu / s_in)


def cold_start(groups: list, d: np.ndarray, free: np.ndarray, P: sp.csr_matrix, q: np.ndarray,
               Ain: sp.csr_matrix | None, hin: np.ndarray, shift: float, mu_min: float,
               dual_scale: float) -> tuple[Iterate, np.ndarray, float]:
    """The start at d: the blocks' slacks M_i(d) raised into the interior, central duals.

    Blocks whose least eigenvalue is below a floor are shifted up to it; the floor is
    max(``shift``, half the worst violation) (CVXOPT shifts every slack by 1 + the violation; a
    per-block shift keeps a warm start). Duals start on the central path of the start,
    Y = μ_g S⁻¹, with one scale μ_g per group (upper LMIs, lower LMIs, linear rows) fitted by
    bounded least squares, μ_g ∈ [``mu_min``, max(1e2, 10 ``mu_min``)], to the stationarity
    residual P d + q − Σ adj(Y), then multiplied by ``dual_scale``: a bound variable shared by
    every block (the bsi scale s) sees the sum of all blocks of a group, so one scale for all
    groups would leave a dual residual of the order of the number of tets on it.
    Returns (the iterate, the scales μ_g, the floor).
    """
    S = [g.M(d) for g in groups]
    lmins = [np.linalg.eigvalsh(s)[:, 0] for s in S]
    floor = max(shift, 0.5 * max(0.0, -min((float(l.min()) for l in lmins), default=0.0)))
    pairs_ = [lifted(s, floor, l) for s, l in zip(S, lmins)]
    S, Y = [a for a, _ in pairs_], [b for _, b in pairs_]
    s_in = np.maximum(hin - (Ain @ d if Ain is not None else 0.0), 1e-2) if Ain is not None else np.zeros(0)
    y_in = 1.0 / s_in
    cols = [-g.adjoint(y)[free] for g, y in zip(groups, Y)]
    if Ain is not None:
        cols.append((Ain.T @ y_in)[free])
    A = np.column_stack(cols)
    lo, hi = mu_min, max(1e2, 10.0 * mu_min)
    if len(free):
        cn = np.maximum(np.linalg.norm(A, axis=0), 1e-300)   # columns scaled to unit norm
        sol = lsq_linear(A / cn, -(P @ d + q)[free], bounds=(lo * cn, hi * cn), method="bvls")
        mus = np.clip(sol.x / cn, lo, hi) * dual_scale
    else:
        mus = np.full(A.shape[1], lo * dual_scale)
    Y = [m_ * y for m_, y in zip(mus, Y)]
    if Ain is not None:
        y_in = mus[-1] * y_in
    return Iterate(d, S, Y, s_in, y_in), mus, floor


def start_shift(fixed: float | None, cold_turn: float, problem: StepProblem, warm: WarmStart,
                warm_x: bool) -> float:
    """The starting slacks' floor: ``fixed`` if set; else ``warm.start_shift``; else 0.5 from a
    cold start or when the rotations turned by more than ``cold_turn`` (mean geodesic angle,
    radians) since the warm iterate's round (``warm.R``), 1e-2 otherwise: a warm iterate near
    the boundary of cones that moved far only shortens the first steps."""
    if fixed is not None:
        return fixed
    if not warm_x:
        return 0.5
    if warm.start_shift is not None:
        return float(warm.start_shift)
    if mean_turn(problem, warm.R) > cold_turn:
        return 0.5
    return 1e-2
