"""Newton directions of the interior point on one factored reduced system.

At the iterate (d, S, Y, s, y) with residuals r_x = P d + q − Σ adj(Y) + Ainᵀ y (dual),
r_z = S − M(d) per block and r_in = Ain d + s − h (primal), a direction for the scaled
complementarity target ds solves, with the NT scaling W (:mod:`.ipm_scaling`),

    K Δd = −r_x + Σ_i Z_iᵀ adj_i(W⁻¹(λ⋄ds) + (WᵀW)⁻¹ r_z) − Ainᵀ(X_in/w + r_in/w²),

then ΔS = −r_z + M_lin(Δd), W⁻ᵀΔS and WΔY = λ⋄ds − W⁻ᵀΔS per block. The predictor uses
ds = −λ∘λ, the corrector −λ∘λ − (W⁻ᵀΔS_a)∘(WΔY_a) + σμe (Mehrotra), and the centrality
correctors add Gondzio's pushes to the corrector's target (:mod:`.ipm_kernels`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from . import ipm_kernels as kern
from .ipm_scaling import NTScaling, max_step


@dataclass
class Direction:
    """One Newton direction: ``dd (N,)`` for d; per group ΔS and ΔY (``dS``, ``dY``, lists of
    (k, p, p); empty without ``full``) and their scaled forms W⁻ᵀΔS and WΔY (``dS_scaled``,
    ``dY_scaled``); for the linear rows Δs, Δy and their scaled forms (``ds_in``, ``dy_in``,
    ``ds_in_scaled``, ``dy_in_scaled``, (r,))."""

    dd: np.ndarray
    dS: list
    dY: list
    dS_scaled: list
    dY_scaled: list
    ds_in: np.ndarray
    dy_in: np.ndarray
    ds_in_scaled: np.ndarray
    dy_in_scaled: np.ndarray


class NewtonStep:
    """The directions available at one iterate, on one factor of the reduced matrix.

    ``groups``: the LMI groups; ``scal``: their NT scalings; ``rx (N,)``, ``rz`` (per group),
    ``rz_in (r,)``: the residuals; ``Ain``: the linear rows (or None) with scaled point
    ``lam_in`` and scaling ``dsc`` = √(s/y); ``solve``: the factor's solve on the free
    unknowns ``free``.
    """

    def __init__(self, groups: list, scal: list[NTScaling], rx: np.ndarray, rz: list, rz_in: np.ndarray,
                 Ain: sp.csr_matrix | None, s_in: np.ndarray, y_in: np.ndarray, solve, free: np.ndarray):
        self.groups, self.scal, self.rx, self.rz, self.rz_in = groups, scal, rx, rz, rz_in
        self.Ain, self.solve, self.free, self.N = Ain, solve, free, len(rx)
        self.lam_in = np.sqrt(s_in * y_in)
        self.dsc = np.sqrt(s_in / y_in) if len(s_in) else s_in  # W = diag(dsc) on the rows

    def direction(self, ds_blocks: list, ds_in: np.ndarray, full: bool = True) -> Direction:
        """The direction for complementarity targets ``ds_blocks`` (per group (k, p, p),
        scaled space) and ``ds_in (r,)``; without ``full`` the blocks' ΔS and ΔY are left out
        (the predictor needs the scaled ones only)."""
        rhs = -self.rx.copy()
        X = []
        for g, sc, ds, r in zip(self.groups, self.scal, ds_blocks, self.rz):
            # X = λ ⋄ ds, W⁻¹(λ⋄ds) + (WᵀW)⁻¹ r_z
            Xb, Ub = kern.direction_rhs(sc.Rinv, sc.lam, sc.G, np.ascontiguousarray(ds), np.ascontiguousarray(r))
            rhs += g.adjoint(Ub)
            X.append(Xb)
        Ain, dsc = self.Ain, self.dsc
        if Ain is not None:
            Xin = ds_in / self.lam_in
            rhs -= Ain.T @ (Xin / dsc + self.rz_in / dsc ** 2)
        dd = np.zeros(self.N)
        dd[self.free] = self.solve(rhs[self.free])
        dS, dY, dSt, dYt = [], [], [], []
        for g, sc, Xb, r in zip(self.groups, self.scal, X, self.rz):
            # ΔS, ΔY and the scaled W⁻ᵀΔs, WΔz
            dSb, dYb, st, zt = kern.direction_blocks(sc.Rinv, Xb, np.ascontiguousarray(r),
                                                     np.ascontiguousarray(g.M(dd, affine=False)), full)
            dS.append(dSb), dY.append(dYb), dSt.append(st), dYt.append(zt)
        if Ain is not None:
            dsi = -self.rz_in - Ain @ dd
            sti = dsi / dsc
            zti = Xin - sti
            dyi = zti / dsc
        else:
            dsi = sti = zti = dyi = np.zeros(0)
        return Direction(dd, dS, dY, dSt, dYt, dsi, dyi, sti, zti)

    def step_length(self, dr: Direction) -> float:
        """The largest α ≤ 1 that keeps every block and row inside its cone along ``dr``."""
        a = 1.0
        for sc, st, zt in zip(self.scal, dr.dS_scaled, dr.dY_scaled):
            a = max_step(sc.lam, st, a)
            a = max_step(sc.lam, zt, a)
        if len(self.lam_in):
            for v in (dr.ds_in_scaled, dr.dy_in_scaled):
                neg = v < 0
                if neg.any():
                    a = min(a, float(np.min(-self.lam_in[neg] / v[neg])))
        return a
