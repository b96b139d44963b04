"""Structured ADMM backend for :class:`~bsi_icp.sv.step.StepProblem`, with certified output.

Splitting (OSQP-style, Stellato et al. 2020, with closed-form cone projections instead of
box clipping). With the stacked affine map ``M x + m0`` of

    upper block i (tet j):  [vec A_j ; Γ_i]  ∈ K↑ = {(A, t): σmax(A) ≤ t}
    lower block i (tet j):  [vec A_j ; γ_i]  ∈ K↓_j = {(A, t): λmin(sym R_jᵀA) ≥ t}
    inequality row r:       (Ain x − bin)_r  ∈ (−∞, 0]

ADMM iterates, for copies z ∈ K = ΠK and scaled duals u,

    x̃  = argmin ½xᵀPx + qᵀx + σ/2‖x − xᵏ‖² + ρ/2‖Mx + m0 − zᵏ + uᵏ‖²_W   s.t. Aeq x = beq
    v   = α (M x̃ + m0) + (1 − α) zᵏ                      (over-relaxation, α ≈ 1.6)
    zᵏ⁺¹ = Π_K(v + uᵏ),   uᵏ⁺¹ = uᵏ + v − zᵏ⁺¹,   xᵏ⁺¹ = α x̃ + (1 − α) xᵏ

W weights block i's rows by its tet's normalized volume (ω extra on the bound scalar row), so
the penalty ρ/2‖·‖²_W is an integral over the mesh like the energies and ρ is scale free.
Because W is constant inside a block, the weighted projection onto K↑ × K↓ is the per-block
Euclidean one (with weight ω on the scalar) of :mod:`bsi_icp.sv.sets`, compiled in
:mod:`.kernels`.

The x-step matrix K = P + σI + ρ MᵀWM does not depend on R, q or c: it is factored once per
(structure_id, ρ) and reused by every Algorithm 2 round. Hard handles (Aeq rows that each fix
one unknown) are eliminated, so equalities hold exactly; K then splits into connected
components (for the cage energies: one n×n Laplacian-like block per coordinate, all equal),
and each distinct component is factored once.

Stopping: OSQP's relative primal/dual residuals. ρ by residual balancing, refactoring only on
a change by more than ``rho_refactor`` ×.

Certificate: ADMM ends slightly infeasible. The returned x is measured with
``problem.residuals`` (σmax vs Γ, λmin(sym RᵀA) vs γ, eq, ineq, det). The solve runs on bounds
tightened by a relative ``margin``; if the measured worst violation is still > ``cert_tol`` or
a det ≤ 0, the margin grows past the measured violation and the solve is repeated warm; if that
fails too, the exact backend (clarabel) solves the problem and ``info.fallback`` says so.
"""

from __future__ import annotations

import dataclasses
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla
from scipy.sparse.csgraph import connected_components

from ...errors import InfeasibleError
from .. import sets
from ..step import StepProblem, StepResult, certify
from .base import SolveInfo, WarmStart, as_warm, settings_of


# ------------------------------------------------------------------------------------------
# Linear algebra of the x-step
# ------------------------------------------------------------------------------------------
class ComponentSolver:
    """Solve K y = r for sparse SPD ``K (n, n)`` by its connected components.

    Singleton components are a diagonal; each distinct larger component is factored once
    (scipy SuperLU, symmetric minimum-degree order, no pivoting: K is SPD) and components with
    the same matrix (the x, y, z coordinates of a map) share the factor and are solved as
    columns of one right-hand side.
    """

    max_groups = 16

    def __init__(self, K: sp.spmatrix):
        K = sp.csr_matrix(K)
        K.sort_indices()
        n = K.shape[0]
        self.n = n
        ncomp, labels = connected_components(K, directed=False)
        sizes = np.bincount(labels, minlength=ncomp)
        single = sizes[labels] == 1
        self.diag_idx = np.flatnonzero(single)
        self.diag = K.diagonal()[self.diag_idx]
        big = np.flatnonzero(sizes > 1)
        self.groups = []  # (factor, idx (size, count))
        if len(big) == 0:
            return
        if len(big) > self.max_groups:  # many small components: one factor for all of them
            idx = np.flatnonzero(~single)
            self.groups.append((self._factor(K[idx][:, idx]), idx[:, None]))
            return
        order = np.argsort(labels, kind="stable")
        starts = np.r_[0, np.cumsum(sizes)]
        reps = []  # (submatrix, list of idx)
        for c in big:
            idx = order[starts[c]:starts[c + 1]]
            sub = K[idx][:, idx]
            for rep in reps:
                if _same_matrix(rep[0], sub):
                    rep[1].append(idx)
                    break
            else:
                reps.append((sub, [idx]))
        for sub, idxs in reps:
            self.groups.append((self._factor(sub), np.stack(idxs, axis=1)))

    @staticmethod
    def _factor(A):
        from .spd import SPDFactor

        return SPDFactor(A)

    def solve(self, r: np.ndarray) -> np.ndarray:
        y = np.empty(self.n)
        y[self.diag_idx] = r[self.diag_idx] / self.diag
        for lu, idx in self.groups:
            y[idx] = lu.solve(r[idx])
        return y

    @property
    def nnz(self) -> int:
        return int(sum(f.nnz for f, _ in self.groups))


def _same_matrix(A: sp.csr_matrix, B: sp.csr_matrix) -> bool:
    if A.shape != B.shape or A.nnz != B.nnz:
        return False
    if not (np.array_equal(A.indptr, B.indptr) and np.array_equal(A.indices, B.indices)):
        return False
    scale = max(np.abs(A.data).max(initial=0.0), 1e-300)
    return bool(np.max(np.abs(A.data - B.data), initial=0.0) <= 1e-13 * scale)


class KKTSolver:
    """Fallback x-step for general equalities: [[K, Aeqᵀ], [Aeq, 0]] by sparse LU."""

    def __init__(self, K: sp.spmatrix, Aeq: sp.spmatrix):
        self.n = K.shape[0]
        Z = sp.csr_matrix((Aeq.shape[0], Aeq.shape[0]))
        self.lu = sla.splu(sp.bmat([[K, Aeq.T], [Aeq, Z]], format="csc"))

    def solve(self, r: np.ndarray, beq: np.ndarray) -> np.ndarray:
        return self.lu.solve(np.r_[r, beq])[: self.n]

    nnz = property(lambda self: int(self.lu.L.nnz + self.lu.U.nnz))


# ------------------------------------------------------------------------------------------
# Per-structure data (independent of R, q, c)
# ------------------------------------------------------------------------------------------
@dataclass
class _Structure:
    N: int
    m: int
    d: int
    J: sp.csr_matrix
    JT: sp.csr_matrix
    up_idx: np.ndarray
    lo_idx: np.ndarray
    Gu: sp.csr_matrix | None
    Gl: sp.csr_matrix | None
    Ain: sp.csr_matrix | None
    wu: np.ndarray      # (ku,) block weights of the upper copies
    wl: np.ndarray
    wi: np.ndarray      # (ni,) inequality row weights
    wcov: np.ndarray    # (m,) total copy weight per block (for the J part of MᵀWM)
    MtWM: sp.csr_matrix
    P: sp.csr_matrix
    free: np.ndarray    # unknowns not fixed by Aeq (selection rows)
    fixed: np.ndarray
    fixed_val: np.ndarray | None
    general_eq: bool
    factors: OrderedDict = field(default_factory=OrderedDict)


def _selection_equalities(Aeq, beq, N):
    """(fixed idx, values) if every row of Aeq fixes one unknown, else None."""
    A = sp.csr_matrix(Aeq)
    A.eliminate_zeros()
    if np.any(np.diff(A.indptr) != 1):
        return None
    cols = A.indices
    vals = np.asarray(beq, dtype=float) / A.data
    order = np.argsort(cols, kind="stable")
    cols, vals = cols[order], vals[order]
    dup = np.flatnonzero(cols[1:] == cols[:-1])
    if len(dup):
        if np.any(np.abs(vals[dup + 1] - vals[dup]) > 1e-12 * np.maximum(1.0, np.abs(vals[dup]))):
            raise InfeasibleError(f"admm: conflicting equality constraints on unknown {int(cols[dup[0]])}; "
                                  "two handles fix the same vertex to different targets")
        keep = np.r_[True, cols[1:] != cols[:-1]]
        cols, vals = cols[keep], vals[keep]
    return cols, vals


def _structure(p: StepProblem, omega: float) -> _Structure:
    N, m, d = p.N, p.m, p.d
    J = sp.csr_matrix(p.J)
    w = np.ones(m) / m if p.weights is None else np.asarray(p.weights, dtype=float)
    w = w / w.sum()
    up_idx = np.asarray(p.upper.idx, dtype=np.int64) if p.upper is not None else np.zeros(0, np.int64)
    lo_idx = np.asarray(p.lower.idx, dtype=np.int64) if p.lower is not None else np.zeros(0, np.int64)
    Gu = sp.csr_matrix(p.upper.G) if len(up_idx) else None
    Gl = sp.csr_matrix(p.lower.G) if len(lo_idx) else None
    wu, wl = w[up_idx], w[lo_idx]
    wcov = np.zeros(m)
    np.add.at(wcov, up_idx, wu)
    np.add.at(wcov, lo_idx, wl)
    Ain = sp.csr_matrix(p.Ain) if p.Ain is not None and p.Ain.shape[0] else None
    if Ain is not None:
        rn = np.asarray(Ain.multiply(Ain).sum(axis=1)).ravel()
        wi = (1.0 / m) / np.maximum(rn, 1e-300)
    else:
        wi = np.zeros(0)
    d2 = d * d
    MtWM = J.T @ sp.diags(np.repeat(wcov, d2)) @ J
    if Gu is not None:
        MtWM = MtWM + omega * (Gu.T @ sp.diags(wu) @ Gu)
    if Gl is not None:
        MtWM = MtWM + omega * (Gl.T @ sp.diags(wl) @ Gl)
    if Ain is not None:
        MtWM = MtWM + Ain.T @ sp.diags(wi) @ Ain
    fixed, fixed_val, general = np.zeros(0, np.int64), None, False
    if p.Aeq is not None and p.Aeq.shape[0]:
        sel = _selection_equalities(p.Aeq, p.beq, N)
        if sel is None:
            general = True
        else:
            fixed, fixed_val = sel
    free = np.setdiff1d(np.arange(N), fixed)
    return _Structure(N, m, d, J, sp.csr_matrix(J.T), up_idx, lo_idx, Gu, Gl, Ain, wu, wl, wi, wcov,
                      sp.csr_matrix(MtWM), sp.csr_matrix(p.P), free, fixed, fixed_val, general)


# ------------------------------------------------------------------------------------------
# Local step without numba (any d): vectorized numpy through sets.py
# ------------------------------------------------------------------------------------------
def _local_numpy(a, b, idx, z, u, alpha, omega, wblk, acc, d, R=None):
    d2 = d * d
    v = np.empty_like(z)
    v[:, :d2] = alpha * a.reshape(-1, d2)[idx] + (1 - alpha) * z[:, :d2]
    v[:, d2] = alpha * b + (1 - alpha) * z[:, d2]
    pt = v + u
    A = pt[:, :d2].reshape(-1, d, d)
    if R is None:
        A2, t2 = sets.project_upper_epigraph(A, pt[:, d2], omega)
    else:
        A2, t2 = sets.project_lower_epigraph(A, R[idx], pt[:, d2], omega)
    z[:, :d2] = A2.reshape(-1, d2)
    z[:, d2] = t2
    u += v - z
    acc.reshape(-1, d2)[idx] += wblk[:, None] * (z[:, :d2] - u[:, :d2])


# ------------------------------------------------------------------------------------------
# The solver
# ------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class AdmmSettings:
    """Settings of :class:`AdmmSolver`.

      eps_abs, eps_rel   OSQP-style stopping tolerances (absolute on block entries, relative
                         for the dual residual); eps_prim_rel relative for the primal one,
                         kept small because the primal residual is what the margin must cover
      max_iter           ADMM iterations per attempt; time_limit (s) per attempt, None = off
      rho                initial penalty (None: balance trace(P) against trace(ρ MᵀWM))
      alpha, sigma       over-relaxation and proximal regularization (σ relative to diag P)
      omega              weight of the bound scalar in the block norm
      adaptive_rho       residual balancing every ``check_every`` iterations; refactor when ρ
                         moves by more than ``rho_refactor``×
      margin             initial relative tightening of the block bounds and inequalities
      cert_tol           certified worst relative violation
      repair_tries       tightened warm re-solves before the exact fallback
      repair_obj_tol     largest relative objective increase accepted from the line-search
                         repair toward the warm start x (used when that x is strictly feasible)
      threads            numba threads for the local step (None: 1 below 20k blocks, else all)
      anderson           memory of the safeguarded Anderson acceleration of the (z, u)
                         fixed-point map (Zhang et al. 2019); 0 turns it off; anderson_reg its
                         relative Tikhonov regularization
      fallback           exact backend name, or None to return uncertified results as such
      use_numba          compiled local steps (3×3 blocks); verbose prints progress;
                         cache_size the problem structures (factors) kept
    """

    eps_abs: float = 1e-7
    eps_rel: float = 1e-5
    eps_prim_rel: float = 1e-7
    max_iter: int = 6000
    time_limit: float | None = None
    rho: float | None = None
    alpha: float = 1.6
    sigma: float = 1e-6
    omega: float = 1.0
    adaptive_rho: bool = True
    rho_refactor: float = 5.0
    check_every: int = 10
    margin: float = 1e-6
    cert_tol: float = 1e-9
    repair_tries: int = 3
    fallback: str | None = "clarabel"
    use_numba: bool = True
    verbose: bool = False
    cache_size: int = 2
    anderson: int = 0
    anderson_reg: float = 1e-10
    threads: int | None = None
    repair_obj_tol: float = 2e-5


@dataclass
class AdmmState:
    """ADMM's iterate for a warm start of the same structure (``structure_id``): the block
    copies and scaled duals ``z_up, u_up (k_up, d²+1)``, ``z_lo, u_lo (k_lo, d²+1)``, the
    inequality rows' ``z_in, u_in (r,)`` and the penalty ``rho``; ``factor_s`` and
    ``factorizations``: the factorizations of the run that produced it; ``anderson``:
    (accepted, rejected) Anderson steps, or None."""

    structure_id: int
    z_up: np.ndarray
    u_up: np.ndarray
    z_lo: np.ndarray
    u_lo: np.ndarray
    z_in: np.ndarray
    u_in: np.ndarray
    rho: float
    factor_s: float = 0.0
    factorizations: int = 0
    anderson: tuple | None = None


@dataclass
class AdmmAttempt:
    """One ADMM run at relative ``margin``: its iterations, whether it met the stopping rule,
    and the certificate's worst residual and min det at its x."""

    margin: float
    iterations: int
    converged: bool
    worst_violation: float
    min_det: float


@dataclass
class AdmmInfo(SolveInfo):
    """``attempts``: the ADMM runs (:class:`AdmmAttempt`); ``repair``: "line_search" when x is
    the repair toward the warm start (at ``theta``); ``fallback``: the exact backend that solved
    the problem instead, or None; ``admm_iterations``: all runs' iterations; ``rho``,
    ``margin``: the last run's; ``factor_s``, ``factorizations``: its factorizations."""

    attempts: list = field(default_factory=list)
    repair: str | None = None
    theta: float | None = None
    fallback: str | None = None
    admm_iterations: int = 0
    rho: float | None = None
    margin: float | None = None
    factor_s: float = 0.0
    factorizations: int = 0


class AdmmSolver:
    """``solve(problem, warm=None) -> StepResult`` by structured ADMM with a certificate
    (settings: :class:`AdmmSettings`, whole or by field name).
    """

    name = "admm"

    def __init__(self, settings: AdmmSettings | None = None, fallback_solver=None, **overrides):
        """``fallback_solver``: the exact backend as an object (default: clarabel when
        ``settings.fallback`` is "clarabel"; :func:`~bsi_icp.sv.solvers.get_solver` builds
        others by name); further keywords: fields of :class:`AdmmSettings`."""
        from ...errors import ConfigError
        from .clarabel import ClarabelSolver

        self.settings = cfg = settings_of(AdmmSettings, settings, overrides)
        if fallback_solver is None and cfg.fallback is not None:
            if cfg.fallback != "clarabel":
                raise ConfigError(f"admm: fallback {cfg.fallback!r}: AdmmSolver builds clarabel; pass another "
                                  "as fallback_solver (get_solver('admm', fallback=NAME) does)")
            fallback_solver = ClarabelSolver()
        self.fallback_solver = fallback_solver
        self._structures: OrderedDict = OrderedDict()

    @property
    def exact(self):
        """The exact backend Algorithm 2 asks when a result fails its certificate."""
        if self.fallback_solver is None:
            from .clarabel import ClarabelSolver

            self.fallback_solver = ClarabelSolver()
        return self.fallback_solver

    # -------------------------------------------------------------- structure and factors
    def _get_structure(self, p: StepProblem) -> _Structure:
        key = p.structure_id
        st = self._structures.get(key)
        if st is None or st.N != p.N:
            st = _structure(p, self.settings.omega)
            self._structures[key] = st
            while len(self._structures) > self.settings.cache_size:
                self._structures.popitem(last=False)
        else:
            self._structures.move_to_end(key)
        return st

    def _sigma(self, st: _Structure) -> float:
        dP = st.P.diagonal()
        scale = float(np.mean(np.abs(dP))) if np.any(dP) else float(np.mean(st.MtWM.diagonal()))
        return self.settings.sigma * max(scale, 1e-300)

    def _factor(self, st: _Structure, p: StepProblem, rho: float):
        f = st.factors.get(rho)
        if f is not None:
            return f, False
        sig = self._sigma(st)
        K = (st.P + rho * st.MtWM + sig * sp.eye(st.N)).tocsr()
        t0 = time.perf_counter()
        if st.general_eq:
            f = {"kind": "kkt", "solver": KKTSolver(K, sp.csr_matrix(p.Aeq))}
        else:
            Kff = K[st.free][:, st.free]
            Kfc = K[st.free][:, st.fixed] if len(st.fixed) else None
            shift = Kfc @ st.fixed_val if Kfc is not None else np.zeros(len(st.free))
            f = {"kind": "free", "solver": ComponentSolver(Kff), "shift": shift}
        f["sigma"] = sig
        f["seconds"] = time.perf_counter() - t0
        st.factors[rho] = f
        while len(st.factors) > 3:
            st.factors.popitem(last=False)
        return f, True

    def _initial_rho(self, st: _Structure) -> float:
        if self.settings.rho is not None:
            return float(self.settings.rho)
        tp = float(np.sum(st.P.diagonal()))
        tm = float(np.sum(st.MtWM.diagonal()))
        return float(np.clip(tp / tm, 1e-6, 1e6)) if tp > 0 and tm > 0 else 1.0

    # ------------------------------------------------------------------------- public
    def solve(self, problem: StepProblem, warm: WarmStart | None = None) -> StepResult:
        warm = as_warm(warm)
        if not (self.settings.use_numba and problem.d == 3):
            return self._solve(problem, warm)
        import numba

        before = numba.get_num_threads()
        threads = self.settings.threads
        want = threads if threads is not None else (1 if problem.m < 20000 else before)
        numba.set_num_threads(max(1, min(int(want), numba.config.NUMBA_NUM_THREADS)))
        try:
            return self._solve(problem, warm)
        finally:
            numba.set_num_threads(before)

    def _solve(self, problem: StepProblem, warm: WarmStart) -> StepResult:
        cfg = self.settings
        t0 = time.perf_counter()
        st = self._get_structure(problem)
        t_build = time.perf_counter() - t0
        info = AdmmInfo()
        margin = float(cfg.margin)
        x_start, state = warm.x_for(problem), warm.admm
        x_best, total_iter = None, 0
        anchor = None  # a strictly feasible point (the round's start) for the line-search repair
        if x_start is not None and certify(problem, x_start, 0.0).certified:
            anchor = x_start.copy()
        for attempt in range(1 + cfg.repair_tries):
            x, state, it, conv = self._admm(problem, st, x_start, state, margin)
            x_start = x
            total_iter += it
            cert = certify(problem, x, cfg.cert_tol)
            info.attempts.append(AdmmAttempt(margin=margin, iterations=it, converged=conv,
                                             worst_violation=cert.worst, min_det=cert.min_det))
            if cert.certified:
                x_best = x
                break
            if anchor is not None:
                xl, theta = _line_search(problem, x, anchor, cfg.cert_tol)
                if xl is not None and problem.objective(xl) - problem.objective(x) <= \
                        cfg.repair_obj_tol * max(1.0, abs(problem.objective(x))):
                    x_best = xl
                    info.repair, info.theta = "line_search", theta
                    break
            # grow the margin past the measured violation (it is relative, like the margin)
            margin = max(4.0 * margin, margin + 2.0 * cert.worst)
        solve_s = time.perf_counter() - t0 - t_build
        if x_best is None:
            if cfg.fallback:
                res = self.fallback_solver.solve(problem)
                info.fallback, info.admm_iterations = cfg.fallback, total_iter
                return dataclasses.replace(res, certificate=certify(problem, res.x, cfg.cert_tol),
                                           warm=WarmStart(x=res.x.copy(), admm=state), info=info,
                                           solve_s=res.solve_s + solve_s,
                                           backend=f"{self.name}>{cfg.fallback}")
            x_best = x
        cert = certify(problem, x_best, cfg.cert_tol)
        info.rho, info.margin = state.rho, margin
        info.factor_s, info.factorizations = state.factor_s, state.factorizations
        # the next round starts (and anchors) at the certified x
        return StepResult(x=x_best, objective=problem.objective(x_best), status="solved",
                          backend=self.name, certificate=cert, build_s=t_build, solve_s=solve_s,
                          iterations=total_iter, warm=WarmStart(x=x_best.copy(), admm=state), info=info)

    # ---------------------------------------------------------------------- ADMM loop
    def _admm(self, p: StepProblem, st: _Structure, x_start: np.ndarray | None, warm: AdmmState | None,
              margin: float):
        """One ADMM run on ``p`` with bounds tightened by ``margin``, from ``x_start (N,)`` and the
        copies and duals of ``warm`` (when of the same structure). Returns (x, state, it, converged)."""
        d, m = st.d, st.m
        d2 = d * d
        alpha, omega = self.settings.alpha, self.settings.omega
        numba_ok = self.settings.use_numba and d == 3
        if numba_ok:
            from . import kernels

        j0 = np.zeros(d2 * m) if p.j0 is None else np.asarray(p.j0, dtype=float)
        ku, kl, ni = len(st.up_idx), len(st.lo_idx), (st.Ain.shape[0] if st.Ain is not None else 0)
        # tightened constants: the copies see Γ − δ·max(|Γ|,1), γ + δ·max(|γ|,1), bin − δ·max(|bin|,1)
        same = warm is not None and warm.structure_id == p.structure_id
        x = np.asarray(x_start, dtype=float).copy() if x_start is not None and len(x_start) == st.N \
            else np.zeros(st.N)
        if st.fixed_val is not None and len(st.fixed):
            x[st.fixed] = st.fixed_val
        g0u = g0l = None
        if ku:
            Gam = st.Gu @ x + p.upper.g0
            g0u = p.upper.g0 - margin * np.maximum(np.abs(Gam), 1.0)
        if kl:
            gam = st.Gl @ x + p.lower.g0
            g0l = p.lower.g0 + margin * np.maximum(np.abs(gam), 1.0)
        bin_ = None
        if ni:
            bin_ = p.bin - margin * np.maximum(np.abs(p.bin), 1.0)
        R9 = np.ascontiguousarray(p.rotations(), dtype=float).reshape(m, d2) if kl else None
        Rfull = p.rotations() if kl else None

        rho = float(warm.rho) if same else self._initial_rho(st)
        fac, fresh = self._factor(st, p, rho)
        factor_s = fac["seconds"] if fresh else 0.0
        n_factor = int(fresh)

        def Mx(xv):
            a = st.J @ xv + j0
            bu = st.Gu @ xv + g0u if ku else None
            bl = st.Gl @ xv + g0l if kl else None
            ai = st.Ain @ xv - bin_ if ni else None
            return a, bu, bl, ai

        if same:
            z_up, u_up = warm.z_up.copy(), warm.u_up.copy()
            z_lo, u_lo = warm.z_lo.copy(), warm.u_lo.copy()
            z_in, u_in = warm.z_in.copy(), warm.u_in.copy()
        else:
            a, bu, bl, ai = Mx(x)
            A = a.reshape(m, d2)
            z_up = np.c_[A[st.up_idx], bu] if ku else np.zeros((0, d2 + 1))
            z_lo = np.c_[A[st.lo_idx], bl] if kl else np.zeros((0, d2 + 1))
            z_in = np.minimum(ai, 0.0) if ni else np.zeros(0)
            u_up, u_lo, u_in = np.zeros_like(z_up), np.zeros_like(z_lo), np.zeros_like(z_in)
        z_up, z_lo = np.ascontiguousarray(z_up), np.ascontiguousarray(z_lo)
        u_up, u_lo = np.ascontiguousarray(u_up), np.ascontiguousarray(u_lo)

        q = np.asarray(p.q, dtype=float)
        wu_o, wl_o = st.wu * omega, st.wl * omega
        cJ = st.JT @ (np.repeat(st.wcov, d2) * j0)  # MᵀW m0, J part

        def acc_from(zu, uu, zl, ul):
            acc = np.zeros(d2 * m)
            Av = acc.reshape(m, d2)
            if ku:
                Av[st.up_idx] += st.wu[:, None] * (zu[:, :d2] - uu[:, :d2])
            if kl:
                Av[st.lo_idx] += st.wl[:, None] * (zl[:, :d2] - ul[:, :d2])
            return acc

        def MtW_rest(zu, uu, zl, ul, zi, ui):
            """The bound and inequality part of MᵀW(z − u − m0)."""
            r = np.zeros(st.N)
            if ku:
                r += st.Gu.T @ (wu_o * (zu[:, d2] - uu[:, d2] - g0u))
            if kl:
                r += st.Gl.T @ (wl_o * (zl[:, d2] - ul[:, d2] - g0l))
            if ni:
                r += st.Ain.T @ (st.wi * (zi - ui + bin_))
            return r

        acc = acc_from(z_up, u_up, z_lo, u_lo)
        shapes = [z_up.shape, z_lo.shape, z_in.shape, u_up.shape, u_lo.shape, u_in.shape]
        aa = _Anderson(self.settings.anderson, self.settings.anderson_reg) if self.settings.anderson > 0 else None
        if aa is not None:
            aa.reset(_pack(z_up, z_lo, z_in, u_up, u_lo, u_in))
        t_start = time.perf_counter()
        converged, it = False, 0
        free = st.free
        while it < self.settings.max_iter:
            it += 1
            sig = fac["sigma"]
            rhs = sig * x - q + rho * (st.JT @ acc - cJ + MtW_rest(z_up, u_up, z_lo, u_lo, z_in, u_in))
            if fac["kind"] == "free":
                xt = x.copy()
                xt[free] = fac["solver"].solve(rhs[free] - fac["shift"])
            else:
                xt = fac["solver"].solve(rhs, p.beq)
            a, bu, bl, ai = Mx(xt)
            acc = np.zeros(d2 * m)
            if numba_ok:
                if ku:
                    kernels.upper_update(a, bu, st.up_idx, z_up, u_up, alpha, omega, st.wu, acc)
                if kl:
                    kernels.lower_update(a, bl, st.lo_idx, R9, z_lo, u_lo, alpha, omega, st.wl, acc)
            else:
                if ku:
                    _local_numpy(a, bu, st.up_idx, z_up, u_up, alpha, omega, st.wu, acc, d)
                if kl:
                    _local_numpy(a, bl, st.lo_idx, z_lo, u_lo, alpha, omega, st.wl, acc, d, Rfull)
            if ni:
                v = alpha * ai + (1 - alpha) * z_in
                z_in = np.minimum(v + u_in, 0.0)
                u_in = u_in + v - z_in
            x = alpha * xt + (1 - alpha) * x
            if aa is not None:
                wv = aa.step(_pack(z_up, z_lo, z_in, u_up, u_lo, u_in))
                if wv is not None:
                    z_up, z_lo, z_in, u_up, u_lo, u_in = _unpack(wv, shapes)
                    acc = acc_from(z_up, u_up, z_lo, u_lo)

            if it % self.settings.check_every == 0 or it == self.settings.max_iter:
                rp, ep, rd, ed = self._residuals(p, st, x, rho, j0, (g0u, g0l, bin_), z_up, u_up, z_lo,
                                                 u_lo, z_in, u_in, wu_o, wl_o)
                if self.settings.verbose:
                    print(f"admm it {it:5d} rho {rho:.3g} prim {rp:.3e}/{ep:.1e} dual {rd:.3e}/{ed:.1e} obj {p.objective(x):.10g}")
                if rp <= ep and rd <= ed:
                    converged = True
                    break
                if self.settings.time_limit is not None and time.perf_counter() - t_start > self.settings.time_limit:
                    break
                if self.settings.adaptive_rho:
                    new = rho * np.sqrt((rp / ep) / max(rd / ed, 1e-300))
                    new = float(np.clip(new, 1e-8, 1e8))
                    if new > rho * self.settings.rho_refactor or new < rho / self.settings.rho_refactor:
                        scale = rho / new
                        u_up *= scale
                        u_lo *= scale
                        u_in = u_in * scale
                        rho = new
                        fac, fresh = self._factor(st, p, rho)
                        factor_s += fac["seconds"] if fresh else 0.0
                        n_factor += int(fresh)
                        acc = acc_from(z_up, u_up, z_lo, u_lo)
                        if aa is not None:
                            aa.reset(_pack(z_up, z_lo, z_in, u_up, u_lo, u_in))
        state = AdmmState(structure_id=p.structure_id, z_up=z_up, u_up=u_up, z_lo=z_lo, u_lo=u_lo,
                          z_in=z_in, u_in=u_in, rho=rho, factor_s=factor_s, factorizations=n_factor,
                          anderson=(aa.accepted, aa.rejected) if aa is not None else None)
        return x, state, it, converged

    def _residuals(self, p, st, x, rho, j0, consts, z_up, u_up, z_lo, u_lo, z_in, u_in, wu_o, wl_o):
        """OSQP residuals (∞-norms) and their tolerances: (r_prim, eps_prim, r_dual, eps_dual)."""
        g0u, g0l, bin_ = consts
        d2 = st.d * st.d
        m = st.m
        A = (st.J @ x + j0).reshape(m, d2)
        rp, mx, mz = 0.0, 0.0, 0.0
        ymat = np.zeros((m, d2))
        ry = np.zeros(st.N)
        for idx, G, g0, z, u, w, wo in ((st.up_idx, st.Gu, g0u, z_up, u_up, st.wu, wu_o),
                                        (st.lo_idx, st.Gl, g0l, z_lo, u_lo, st.wl, wl_o)):
            if not len(idx):
                continue
            Ai = A[idx]
            b = G @ x + g0
            rp = max(rp, np.abs(Ai - z[:, :d2]).max(), np.abs(b - z[:, d2]).max())
            mx = max(mx, np.abs(Ai).max(), np.abs(b).max())
            mz = max(mz, np.abs(z).max())
            ymat[idx] += w[:, None] * u[:, :d2]
            ry += G.T @ (wo * u[:, d2])
        if st.Ain is not None:
            ai = st.Ain @ x - bin_
            rp = max(rp, np.abs(ai - z_in).max())
            mx = max(mx, np.abs(ai).max())
            mz = max(mz, np.abs(z_in).max())
            ry += st.Ain.T @ (st.wi * u_in)
        eps_p = self.settings.eps_abs + self.settings.eps_prim_rel * max(mx, mz)
        My = rho * (st.JT @ ymat.ravel() + ry)
        Px = st.P @ x
        q = np.asarray(p.q, dtype=float)
        g = Px + q + My
        f = st.free
        if st.general_eq:  # remove the part in the range of Aeqᵀ by least squares
            Aeq = sp.csr_matrix(p.Aeq)
            nu = sla.lsqr(Aeq.T, -g, atol=1e-14, btol=1e-14)[0]
            g = g + Aeq.T @ nu
            f = np.arange(st.N)
        rd = float(np.abs(g[f]).max()) if len(f) else 0.0
        scale_d = max(np.abs(Px[f]).max(initial=0), np.abs(q[f]).max(initial=0), np.abs(My[f]).max(initial=0))
        eps_d = self.settings.eps_rel * max(scale_d, 1e-300) + self.settings.eps_abs * 1e-3 * scale_d
        return rp, eps_p, rd, eps_d


def _line_search(p: StepProblem, x: np.ndarray, anchor: np.ndarray, tol: float, steps: int = 30):
    """Smallest θ (by bisection) with (1 − θ) x + θ anchor certified; anchor strictly feasible.

    The feasible set is convex, so certified θ form an interval ending at 1. Returns
    (x(θ), θ), or (None, None) if the anchor itself does not certify.
    """
    lo, hi = 0.0, 1.0
    if not certify(p, anchor, tol).certified:
        return None, None
    for _ in range(steps):
        mid = 0.5 * (lo + hi)
        if certify(p, (1 - mid) * x + mid * anchor, tol).certified:
            hi = mid
        else:
            lo = mid
        if hi < 1e-12:
            break
    return (1 - hi) * x + hi * anchor, hi


def _pack(*arrays) -> np.ndarray:
    return np.concatenate([np.ravel(a) for a in arrays])


def _unpack(w: np.ndarray, shapes) -> list:
    out, o = [], 0
    for shp in shapes:
        k = int(np.prod(shp))
        out.append(np.ascontiguousarray(w[o:o + k].reshape(shp)))
        o += k
    return out


class _Anderson:
    """Safeguarded type-II Anderson acceleration of a fixed-point map w ↦ G(w).

    ``step(g)`` receives G(w) for the current w and returns the next w (or None to keep g).
    With f = G(w) − w and the last ``mem`` differences ΔF, ΔG, the extrapolation is
    g − ΔG γ, γ = argmin ‖f − ΔF γ‖ (ridge-regularized). Safeguard (Zhang et al. 2019): if the
    residual of an extrapolated point is larger than that of the last plain step, fall back to
    the plain image of the last accepted point and clear the memory.
    """

    def __init__(self, mem: int, reg: float):
        self.mem, self.reg = mem, reg
        self.accepted = self.rejected = 0

    def reset(self, w):
        self.w = w.copy()
        self.dF, self.dG = [], []
        self.f_prev = self.g_prev = None
        self.r_plain = np.inf
        self.last_was_aa = False
        self.g_safe = None

    def step(self, g):
        f = g - self.w
        r = float(f @ f)
        if self.last_was_aa and r > self.r_plain:
            # the extrapolated point did worse than the plain step would have: go back
            self.rejected += 1
            self.w = self.g_safe
            self.dF, self.dG = [], []
            self.f_prev = self.g_prev = None
            self.last_was_aa = False
            return self.w.copy()
        self.r_plain = r
        if self.f_prev is not None:
            self.dF.append(f - self.f_prev)
            self.dG.append(g - self.g_prev)
            if len(self.dF) > self.mem:
                self.dF.pop(0)
                self.dG.pop(0)
        self.f_prev, self.g_prev = f, g
        if not self.dF:
            self.w = g
            self.last_was_aa = False
            return None
        F = np.stack(self.dF, axis=1)
        H = F.T @ F
        H += (self.reg * np.trace(H) + 1e-300) * np.eye(len(H))
        gam = np.linalg.solve(H, F.T @ f)
        w = g - np.stack(self.dG, axis=1) @ gam
        self.g_safe = g
        self.w = w
        self.last_was_aa = True
        self.accepted += 1
        return w.copy()
