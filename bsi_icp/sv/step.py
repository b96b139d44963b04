"""StepProblem: the one convex problem every round of Algorithm 2 solves (paper eq. 12).

    minimize    ½ xᵀ P x + qᵀ x + c
    subject to  Aeq x = beq,   Ain x ≤ bin,
                σmax(A_j) ≤ Γ_j(x)              for j in upper.idx      (A_j ∈ C^Γ_j, eq. 5)
                sym(R_jᵀ A_j) ⪰ γ_j(x) I        for j in lower.idx      (A_j ∈ R_j C_γ_j, eq. 7)

with the d×d blocks ``A_j`` affine in x, ``vec(A_j) = (J x + j0)[d²j : d²(j+1)]`` (row-major
vec), and the bounds affine in x, ``Γ = G_up x + g0_up``, ``γ = G_lo x + g0_lo``.

x stacks the mesh unknowns U (n, d) raveled row-major and any extra scalars (the global scale s
of bsi, per-tet γ_j of bcd, τ of eqc, per-tet Γ_j, γ_j of lscm/l1cm); ``names`` maps each group
to its slice of x. Every backend solves exactly this form, so backends can be cross-checked on
the same instance.
"""

from __future__ import annotations

import dataclasses
import itertools
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

_ids = itertools.count()


@dataclass(frozen=True)
class Bound:
    """Bounds ``b_i = (G x)_i + g0_i`` on blocks ``idx``: ``idx (k,) int``, ``G (k, N)``, ``g0 (k,)``."""

    idx: np.ndarray
    G: sp.csr_matrix
    g0: np.ndarray

    def values(self, x: np.ndarray) -> np.ndarray:
        return self.G @ x + self.g0


@dataclass(frozen=True)
class StepProblem:
    """One convex round of Algorithm 2. See the module docstring for the math.

    Shapes: N unknowns, m blocks of size d×d.
    ``P (N, N)`` symmetric PSD (both triangles stored), ``q (N,)``, ``J (m d², N)``,
    ``j0 (m d²,)``, ``R (m, d, d)`` rotations of the lower constraints (identity when None),
    ``weights (m,)`` positive block weights (normalized volumes) that backends may use for
    scaling, ``Aeq (e, N)``, ``Ain (i, N)``.
    ``structure_id`` is shared by problems that differ only in ``R``, ``q`` and ``c`` (the
    rounds of one Algorithm 2 run), so a backend may reuse a factorization.
    """

    P: sp.csc_matrix
    q: np.ndarray
    J: sp.csr_matrix
    d: int = 3
    c: float = 0.0
    j0: np.ndarray | None = None
    upper: Bound | None = None
    lower: Bound | None = None
    R: np.ndarray | None = None
    Aeq: sp.csr_matrix | None = None
    beq: np.ndarray | None = None
    Ain: sp.csr_matrix | None = None
    bin: np.ndarray | None = None
    weights: np.ndarray | None = None
    names: dict = field(default_factory=dict)
    structure_id: int = field(default_factory=lambda: next(_ids))

    # ------------------------------------------------------------------ sizes
    @property
    def N(self) -> int:
        return self.P.shape[0]

    @property
    def m(self) -> int:
        return self.J.shape[0] // (self.d * self.d)

    # ------------------------------------------------------------- evaluation
    def objective(self, x: np.ndarray) -> float:
        """½ xᵀPx + qᵀx + c."""
        return float(0.5 * x @ (self.P @ x) + self.q @ x + self.c)

    def blocks(self, x: np.ndarray) -> np.ndarray:
        """The blocks A_j at x, ``(m, d, d)``."""
        a = self.J @ x
        if self.j0 is not None:
            a = a + self.j0
        return a.reshape(-1, self.d, self.d)

    def rotations(self) -> np.ndarray:
        if self.R is not None:
            return self.R
        return np.broadcast_to(np.eye(self.d), (self.m, self.d, self.d))

    def with_round(self, R: np.ndarray | None = None, q: np.ndarray | None = None,
                   c: float | None = None) -> "StepProblem":
        """A copy for the next round: new rotations (and linear term), same structure_id."""
        changes = {}
        if R is not None:
            changes["R"] = np.ascontiguousarray(R, dtype=float)
        if q is not None:
            changes["q"] = np.asarray(q, dtype=float)
        if c is not None:
            changes["c"] = float(c)
        return dataclasses.replace(self, **changes)

    def block_measures(self, x: np.ndarray) -> dict:
        """What the bounds are checked against, measured at x: ``smax`` σmax(A_j) on the upper
        blocks (order of ``upper.idx``); ``lmin`` λmin(sym R_jᵀA_j), ``smin`` σmin(A_j) and
        ``det`` det A_j on the lower ones (order of ``lower.idx``). One batched SVD covers both
        kinds of block (3×3 blocks: one compiled pass, :mod:`.measures`). Pass the result to
        :meth:`bound_gaps` and :meth:`residuals` to measure once."""
        A = self.blocks(x)
        up = self.upper.idx if self.upper is not None else np.zeros(0, np.int64)
        lo = self.lower.idx if self.lower is not None else np.zeros(0, np.int64)
        if self.d == 3:
            from .measures import measure3

            return measure3(A, self.rotations() if len(lo) else None, up, lo)
        both, inv = np.unique(np.concatenate([up, lo]), return_inverse=True)
        sv = np.linalg.svd(A[both], compute_uv=False) if len(both) else np.zeros((0, A.shape[1]))
        out = {"smax": sv[inv[:len(up)], 0]}
        if len(lo):
            Al = A[lo]
            M = np.einsum("jca,jcb->jab", self.rotations()[lo], Al)
            out["lmin"] = np.linalg.eigvalsh(0.5 * (M + M.transpose(0, 2, 1)))[:, 0]
            out["smin"] = sv[inv[len(up):], -1]
            out["det"] = np.linalg.det(Al)
        return out

    def bound_gaps(self, x: np.ndarray, measures: dict | None = None) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Absolute gaps at x: ``Γ − σmax(A)`` on the upper blocks and ``λmin(sym RᵀA) − γ`` on
        the lower ones (negative = violated), each ``(k,)`` or None without such bounds."""
        meas = measures if measures is not None else self.block_measures(x)
        up = lo = None
        if self.upper is not None and len(self.upper.idx):
            up = self.upper.values(x) - meas["smax"]
        if self.lower is not None and len(self.lower.idx):
            lo = meas["lmin"] - self.lower.values(x)
        return up, lo

    def residuals(self, x: np.ndarray, measures: dict | None = None) -> dict:
        """Constraint residuals at x, measured directly (not from any solver's report).

        Returns ``eq`` (max |Aeq x − beq|), ``ineq`` (max (Ain x − bin)_+),
        ``upper`` (max relative excess of σmax over Γ), ``lower`` (max relative shortfall of
        λmin(sym RᵀA) below γ), ``sigma_lower`` (the same for σmin, the guarantee itself)
        and ``min_det`` over the blocks with a lower bound (+inf when there are none).
        Relative means divided by max(|bound|, 1). ``measures``: :meth:`block_measures` at x.
        """
        out = {"eq": 0.0, "ineq": 0.0, "upper": 0.0, "lower": 0.0, "sigma_lower": 0.0,
               "min_det": float("inf")}
        if self.Aeq is not None and self.Aeq.shape[0]:
            out["eq"] = float(np.max(np.abs(self.Aeq @ x - self.beq)))
        if self.Ain is not None and self.Ain.shape[0]:
            out["ineq"] = float(max(0.0, np.max(self.Ain @ x - self.bin)))
        meas = measures if measures is not None else self.block_measures(x)
        if self.upper is not None and len(self.upper.idx):
            G = self.upper.values(x)
            out["upper"] = float(max(0.0, np.max((meas["smax"] - G) / np.maximum(np.abs(G), 1.0))))
        if self.lower is not None and len(self.lower.idx):
            g = self.lower.values(x)
            scale = np.maximum(np.abs(g), 1.0)
            out["lower"] = float(max(0.0, np.max((g - meas["lmin"]) / scale)))
            out["sigma_lower"] = float(max(0.0, np.max((g - meas["smin"]) / scale)))
            out["min_det"] = float(np.min(meas["det"]))
        return out

    def worst_violation(self, x: np.ndarray) -> float:
        """The largest of the residuals (relative for the block bounds)."""
        r = self.residuals(x)
        return max(r["eq"], r["ineq"], r["upper"], r["lower"])


@dataclass
class WorkingSet:
    """Which block bounds an active-set solve kept, for the next round's seed.

    ``m``: the number of blocks of the problem they belong to; ``active``, ``tight`` and
    ``band``: ``(2, m)`` bool (row 0 upper, row 1 lower bounds): the final working set, the
    bounds within ``seed_slack`` of their limit and those within ``seed_band``.
    """

    m: int
    tight: np.ndarray
    band: np.ndarray
    active: np.ndarray | None = None


@dataclass
class WarmStart:
    """What a solve starts from; every field may be None (a cold start).

    ``x (N,)``        a point near the solution: the previous round's minimizer (the exact
                      backends solve relative to it; the active set measures its bounds there)
    ``R (k, 3, 3)``   the rotations of x's round's lower blocks (how far the cones turned)
    ``start_shift``   least eigenvalue the interior point's starting slacks are raised to
    ``keep_state``    ask the interior point to return an interior iterate (``state``)
    ``state``         an interior iterate of the same problem on fewer blocks
                      (:class:`bsi_icp.sv.solvers.ipm_start.InteriorState`)
    ``working``       the active set's seeds (:class:`WorkingSet`)
    ``admm``          ADMM's copies, duals and penalty (:class:`bsi_icp.sv.solvers.admm.AdmmState`)
    """

    x: np.ndarray | None = None
    R: np.ndarray | None = None
    start_shift: float | None = None
    keep_state: bool = False
    state: object = None
    working: WorkingSet | None = None
    admm: object = None

    def x_for(self, problem: StepProblem) -> np.ndarray | None:
        """x as floats when it has the problem's N unknowns, else None."""
        if self.x is None or len(self.x) != problem.N:
            return None
        return np.asarray(self.x, dtype=float)

    def replace(self, **changes) -> "WarmStart":
        return dataclasses.replace(self, **changes)


@dataclass
class SolveInfo:
    """Diagnostics of one solve; backends extend it with their own fields."""


CERT_TOL = 1e-9  # relative residual a certified x may leave (the backends' margins cover it)


@dataclass(frozen=True)
class StepCertificate:
    """The residuals of x against a StepProblem's constraints, measured from x alone.

    ``eq``, ``ineq``, ``upper``, ``lower``, ``sigma_lower`` and ``min_det`` as in
    :meth:`StepProblem.residuals` (relative for the block bounds; ``min_det`` is +inf without
    lower bounds). x is certified when every residual is ≤ ``tol`` and every lower-bounded
    block has det A_j > 0: then σmax(A_j) ≤ Γ_j(1 + tol) and σmin(A_j) ≥ γ_j(1 − tol) with
    A_j orientation-preserving, on every bounded block.
    """

    eq: float
    ineq: float
    upper: float
    lower: float
    sigma_lower: float
    min_det: float
    tol: float = CERT_TOL

    @property
    def worst(self) -> float:
        """The largest residual."""
        return max(self.eq, self.ineq, self.upper, self.lower, self.sigma_lower)

    @property
    def certified(self) -> bool:
        w = self.worst
        return bool(np.isfinite(w) and w <= self.tol and self.min_det > 0)

    def with_tol(self, tol: float) -> "StepCertificate":
        return dataclasses.replace(self, tol=float(tol))


def certify(problem: StepProblem, x: np.ndarray, tol: float = CERT_TOL,
            measures: dict | None = None) -> StepCertificate:
    """The :class:`StepCertificate` of ``x (N,)`` for ``problem`` at relative tolerance ``tol``
    (``measures``: :meth:`StepProblem.block_measures` at x, when already computed)."""
    r = problem.residuals(x, measures)
    return StepCertificate(eq=r["eq"], ineq=r["ineq"], upper=r["upper"], lower=r["lower"],
                       sigma_lower=r["sigma_lower"], min_det=r["min_det"], tol=float(tol))


@dataclass
class StepResult:
    """What a backend returns: the minimizer x (N,), its objective, and how it was found.

    ``certificate`` is measured from x (:func:`certify`); ``status`` is "solved" only when it
    holds (a backend that reports "solved" for an x that fails it gets "uncertified").
    ``warm`` is what a later solve of the next round starts from (:class:`WarmStart`);
    ``info`` the backend's diagnostics (a :class:`SolveInfo`).
    """

    x: np.ndarray
    objective: float
    status: str
    backend: str
    certificate: StepCertificate
    build_s: float = 0.0
    solve_s: float = 0.0
    iterations: int = 0
    warm: WarmStart | None = None
    info: SolveInfo | None = None

    def __post_init__(self):
        if self.status == "solved" and not self.certificate.certified:
            self.status = "uncertified"

    @property
    def certified(self) -> bool:
        return self.certificate.certified

    @property
    def worst_violation(self) -> float:
        return self.certificate.worst

    @property
    def min_det(self) -> float:
        return self.certificate.min_det


# ---------------------------------------------------------------------------------------
# Small helpers shared by builders: quadratic forms over x and sparse selections.
# ---------------------------------------------------------------------------------------
@dataclass
class Quadratic:
    """½ xᵀPx + qᵀx + c over N unknowns; sums with ``+`` and scales with ``*``."""

    P: sp.csr_matrix
    q: np.ndarray
    c: float = 0.0

    @staticmethod
    def zero(N: int) -> "Quadratic":
        return Quadratic(sp.csr_matrix((N, N)), np.zeros(N), 0.0)

    @staticmethod
    def least_squares(M: sp.spmatrix, r: np.ndarray, w: np.ndarray | float = 1.0) -> "Quadratic":
        """Σ_i w_i (M x − r)_i² as ½ xᵀ(2MᵀWM)x − (2MᵀWr)ᵀx + rᵀWr."""
        M = sp.csr_matrix(M)
        w = np.broadcast_to(np.asarray(w, dtype=float), (M.shape[0],))
        WM = sp.diags(w) @ M
        return Quadratic(sp.csr_matrix(2.0 * (M.T @ WM)), -2.0 * (WM.T @ r), float(r @ (w * r)))

    def __add__(self, other: "Quadratic") -> "Quadratic":
        return Quadratic(self.P + other.P, self.q + other.q, self.c + other.c)

    def __mul__(self, s: float) -> "Quadratic":
        return Quadratic(self.P * s, self.q * s, self.c * s)

    __rmul__ = __mul__

    def value(self, x: np.ndarray) -> float:
        return float(0.5 * x @ (self.P @ x) + self.q @ x + self.c)

    def pad(self, N: int) -> "Quadratic":
        """The same form on N ≥ current unknowns (new unknowns appended, not involved)."""
        n0 = self.P.shape[0]
        if n0 == N:
            return self
        P = sp.csr_matrix((self.P.tocoo().data, (self.P.tocoo().row, self.P.tocoo().col)), shape=(N, N))
        return Quadratic(P, np.concatenate([self.q, np.zeros(N - n0)]), self.c)


def pad_columns(M: sp.spmatrix, N: int) -> sp.csr_matrix:
    """M with zero columns appended up to N columns."""
    M = sp.csr_matrix(M)
    if M.shape[1] == N:
        return M
    return sp.csr_matrix((M.data, M.indices, M.indptr), shape=(M.shape[0], N))
