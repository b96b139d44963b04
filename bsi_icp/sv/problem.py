"""Assemble the StepProblem of a simplicial map: energy + space + positional constraints.

The unknowns are x = [U.ravel() (3n), extras] (see :class:`~bsi_icp.sv.spaces.Layout`).
Functionals in the singular values (section 6.1) use per-tet bound unknowns Γ_j, γ_j with
σmax(A_j) ≤ Γ_j and A_j ∈ R_j C_γ_j:

    lscm  Σ_j |t_j| (Γ_j − γ_j)²        l1cm  Σ_j |t_j| (Γ_j − γ_j)        eqc  τ

and the space then bounds those unknowns linearly (Γ_j ≤ Γ_space, γ_j ≥ γ_space, γ_j ≥ 0).
The arap term is the only one that changes between rounds (through R_j); :meth:`round`
returns the StepProblem of a round for given rotations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp

from ..errors import ConfigError
from . import energies
from .spaces import Layout, Space, space_bounds, _rows
from .step import Bound, Quadratic, StepProblem, pad_columns
from .jacobians import TetOperators


@dataclass
class Handles:
    """Positional constraints u_idx = targets, ``idx (k,)``, ``targets (k, 3)``; hard or soft."""

    idx: np.ndarray
    targets: np.ndarray
    hard: bool = True
    weight: float = 1e3


@dataclass
class SimplicialProblem:
    """A StepProblem template for one mesh, with its layout and the per-round arap term."""

    mesh: TetOperators
    base: StepProblem
    layout: Layout
    energy: str
    space: Space
    arap_weight: float = 0.0
    quad_u: Quadratic | None = None  # the U-only quadratic part (for reporting)
    info: dict = field(default_factory=dict)

    def round(self, R: np.ndarray) -> StepProblem:
        """The StepProblem of a round with rotations ``R (m, 3, 3)`` (lower sets and arap)."""
        if self.arap_weight == 0.0 or R is None:
            return self.base.with_round(R=R)
        qa, ca = energies.arap_linear_term(self.mesh, R)
        q = self.base.q.copy()
        q[: 3 * self.mesh.n] += self.arap_weight * qa
        return self.base.with_round(R=R, q=q, c=self.base.c + self.arap_weight * ca)

    def U(self, x: np.ndarray) -> np.ndarray:
        return x[: 3 * self.mesh.n].reshape(-1, 3)

    def initial_x(self, U0: np.ndarray) -> np.ndarray:
        """x for a map U0 with the extras set as tightly as U0 allows (feasible if U0 is)."""
        x = np.zeros(self.layout.N)
        x[: 3 * self.mesh.n] = np.asarray(U0, dtype=float).ravel()
        from .measures import extreme_singular_values   # compiled for tets: the ICP loop builds one x per step

        smax, smin = extreme_singular_values(self.mesh.jacobians(U0))
        names, k = self.layout.names, self.space.k
        if "s" in names:
            x[names["s"]] = max(np.sqrt(smax.max() * smin.min()), self.space.min_scale)
        if "gamma" in names:
            x[names["gamma"]] = np.maximum(smin, self.space.min_scale)
        if "tau" in names:
            x[names["tau"]] = max(float(np.max(smax - k * np.maximum(smin, self.space.min_scale))),
                                  self.space.tau_floor)
        if "Gv" in names:
            x[names["Gv"]] = smax
            x[names["gv"]] = smin
        return x


def build(mesh: TetOperators, energy: str = "arap", space: Space = Space(), handles: Handles | None = None,
          extra: Quadratic | None = None, weights: dict | None = None) -> SimplicialProblem:
    """The StepProblem template of ``energy`` over ``space`` with ``handles`` and an ``extra``
    quadratic on U (e.g. a registration fitting term).

    ``weights`` scales the terms: ``{"arap": 1, "aaap": 1, "dirichlet": 1}``; the named
    ``energy`` gets weight 1 unless given. eqc needs the eqc space (see :func:`eqc_problem`).
    """
    if energy not in energies.ENERGIES:
        raise ConfigError(f"unknown energy {energy!r}; choose one of {', '.join(energies.ENERGIES)}")
    if energy == "eqc" and space.name != "eqc":
        raise ConfigError("energy eqc runs over its own feasibility space; use sv.algorithm.eqc")
    if energy != "eqc" and space.name == "eqc":
        raise ConfigError("the eqc space goes only with the eqc energy")
    w = dict(weights or {})
    if energy in ("arap", "aaap", "dirichlet"):
        w.setdefault(energy, 1.0)
    m, n = mesh.m, mesh.n
    layout = Layout(n)
    spec = space_bounds(space, layout, m)

    quad_u = Quadratic.zero(3 * n)
    if w.get("aaap"):
        quad_u = quad_u + energies.aaap(mesh) * w["aaap"]
    if w.get("dirichlet") or w.get("arap"):  # arap's P equals dirichlet's
        quad_u = quad_u + energies.dirichlet(mesh) * (w.get("dirichlet", 0.0) + w.get("arap", 0.0))
    if handles is not None and not handles.hard:
        quad_u = quad_u + energies.positional(n, handles.idx, handles.targets, handles.weight)
    if extra is not None:
        quad_u = quad_u + extra

    ineq_rows = []
    upper_terms = spec.upper_cols if spec else []
    lower_terms = spec.lower_cols if spec else []
    upper_const = spec.upper_const if spec else None
    lower_const = spec.lower_const if spec else None
    obj_extra = []  # (cols, diag P, q) on extras

    if energy in ("lscm", "l1cm"):
        Gv = layout.add("Gv", m)
        gv = layout.add("gv", m)
        gcol, Gcol = np.arange(gv.start, gv.stop), np.arange(Gv.start, Gv.stop)
        # space bounds become linear inequalities on the bound unknowns
        if spec is not None:
            ineq_rows.append(("Gv<=space", Gcol, upper_terms, upper_const))
            ineq_rows.append(("gv>=space", gcol, lower_terms, lower_const))
        upper_terms, upper_const = [(Gcol, np.ones(m))], np.zeros(m)
        lower_terms, lower_const = [(gcol, np.ones(m))], np.zeros(m)
        obj_extra.append((energy, Gcol, gcol))
    N = layout.N

    def affine(terms, const):
        G = sp.csr_matrix((m, N))
        for cols, coef in terms:
            G = G + _rows(cols, coef, N)
        return sp.csr_matrix(G), np.asarray(const, dtype=float)

    # ---- objective
    Q = quad_u.pad(N)
    P, q, c = sp.csr_matrix(Q.P), Q.q.copy(), Q.c
    vol = mesh.volumes
    for name, Gcol, gcol in obj_extra:
        D = _rows(Gcol, np.ones(m), N) - _rows(gcol, np.ones(m), N)  # Γ_j − γ_j
        if name == "lscm":
            P = P + 2.0 * (D.T @ sp.diags(vol) @ D)
        else:
            q = q + D.T @ vol
    if energy == "eqc":
        q[layout.names["tau"]] += 1.0

    # ---- inequalities
    Ain_blocks, bin_blocks = [], []
    if spec is not None:
        for cols, coef, rhs in spec.ineq:
            Ain_blocks.append(_rows(cols, coef, N))
            bin_blocks.append(rhs)
    for kind, vcols, terms, const in ineq_rows:
        Gs, g0 = affine(terms, const)
        V = _rows(vcols, np.ones(m), N)
        if kind == "Gv<=space":      # Γv − Γspace(x) ≤ g0
            Ain_blocks.append(sp.csr_matrix(V - Gs))
            bin_blocks.append(g0)
        else:                        # γspace(x) − γv ≤ −g0
            Ain_blocks.append(sp.csr_matrix(Gs - V))
            bin_blocks.append(-g0)
    if energy in ("lscm", "l1cm"):   # γ_j ≥ 0 keeps det ≥ 0 even with no space
        gcol = np.arange(layout.names["gv"].start, layout.names["gv"].stop)
        Ain_blocks.append(_rows(gcol, -np.ones(m), N))
        bin_blocks.append(-space.min_scale * np.ones(m) if space.name != "none" else np.zeros(m))
    Ain = sp.vstack(Ain_blocks).tocsr() if Ain_blocks else None
    bin_ = np.concatenate(bin_blocks) if bin_blocks else None

    # ---- equalities
    Aeq = beq = None
    if handles is not None and handles.hard:
        Aeq = pad_columns(energies.selection(n, handles.idx), N)
        beq = np.asarray(handles.targets, dtype=float).reshape(-1)

    upper = lower = None
    if upper_const is not None:
        G, g0 = affine(upper_terms, upper_const)
        upper = Bound(np.arange(m), G, g0)
    if lower_const is not None:
        G, g0 = affine(lower_terms, lower_const)
        lower = Bound(np.arange(m), G, g0)

    base = StepProblem(P=sp.csc_matrix(P), q=q, c=c, J=pad_columns(mesh.B, N), d=3,
                       upper=upper, lower=lower, R=None, Aeq=Aeq, beq=beq, Ain=Ain, bin=bin_,
                       weights=vol, names=dict(layout.names))
    return SimplicialProblem(mesh, base, layout, energy, space, float(w.get("arap", 0.0)), quad_u)
