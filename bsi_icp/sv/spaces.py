"""Spaces of simplicial maps (paper §6.1) as affine bounds on the per-tet singular values.

    none         no singular-value bound (orientation is still kept by γ_j ≥ 0 where an
                 energy introduces bound variables)
    bi(k)        1/k ≤ σmin(A_j) ≤ σmax(A_j) ≤ k                         Γ = k,   γ = 1/k
    bsi(k)       s/k ≤ σmin(A_j) ≤ σmax(A_j) ≤ s·k, global scale s free  Γ = k s, γ = s/k
    bcd(k)       σmax(A_j) ≤ k σmin(A_j), per-tet γ_j free                Γ_j = k γ_j
    eqc(k)       σmax(A_j) ≤ k σmin(A_j) + τ, per-tet γ_j and τ free       Γ_j = k γ_j + τ

(γ enters through the convex R_j C_γ constraint, which implies σmin ≥ γ and det ≥ 0.)
Scales s and γ_j are kept above ``min_scale`` so that det A_j > 0 strictly (injectivity).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp

from ..errors import ConfigError

SPACES = ("none", "bi", "bsi", "bcd", "eqc")


@dataclass(frozen=True, eq=False)
class Space:
    """A space name and its bound k ≥ 1 (ignored by ``none``); ``k_tet (m,)``, for bi and bsi,
    tightens the bound of each tet j to min(k, k_tet[j]) (each ≥ 1, inf for k)."""

    name: str = "none"
    k: float = 2.0
    min_scale: float = 1e-4
    tau_floor: float = -1.0
    k_tet: np.ndarray | None = None

    def __post_init__(self):
        if self.name not in SPACES:
            raise ConfigError(f"unknown space {self.name!r}; choose one of {', '.join(SPACES)}")
        if self.name != "none" and not (np.isfinite(self.k) and self.k >= 1.0):
            raise ConfigError(f"space {self.name}: k must be a number ≥ 1, got {self.k}")
        if self.k_tet is not None:
            if self.name not in ("bi", "bsi"):
                raise ConfigError(f"space {self.name}: per-tet bounds are for bi and bsi")
            kt = np.asarray(self.k_tet, dtype=float)
            if not np.all(kt >= 1.0):   # inf: the global k
                raise ConfigError(f"space {self.name}: per-tet bounds must be numbers ≥ 1")

    def bounds(self, m: int) -> np.ndarray:
        """The bound of each of ``m`` tets: ``(m,)``."""
        if self.k_tet is None:
            return np.full(m, float(self.k))
        kt = np.asarray(self.k_tet, dtype=float)
        if kt.shape != (m,):
            raise ConfigError(f"space {self.name}: {kt.shape[0]} per-tet bounds for {m} tets")
        return np.minimum(kt, float(self.k))


class Layout:
    """Unknown layout x = [U.ravel() (3n), extras…]; ``add`` appends a named group."""

    def __init__(self, n_vertices: int, dim: int = 3):
        self.n = n_vertices
        self.N = dim * n_vertices
        self.names = {"U": slice(0, self.N)}

    def add(self, name: str, size: int) -> slice:
        s = slice(self.N, self.N + size)
        self.names[name] = s
        self.N += size
        return s


def _rows(cols: np.ndarray, vals: np.ndarray, N: int) -> sp.csr_matrix:
    """One row per entry: row i has ``vals[i]`` at column ``cols[i]``."""
    k = len(cols)
    return sp.csr_matrix((vals, (np.arange(k), cols)), shape=(k, N))


@dataclass
class BoundSpec:
    """Affine bound expressions before the layout is final (columns refer to the layout)."""

    upper_cols: list  # list of (col array, coef array) pairs per term, summed
    upper_const: np.ndarray
    lower_cols: list
    lower_const: np.ndarray
    ineq: list  # list of (col, coef, rhs): coef * x[col] <= rhs, vectorized arrays


def space_bounds(space: Space, layout: Layout, m: int) -> BoundSpec | None:
    """Bounds Γ_j, γ_j of ``space`` for m tets, adding its extra unknowns to ``layout``.

    Returns None for ``none``. Terms are (columns (m,), coefficients (m,)); the affine bound is
    Σ coef · x[col] + const.
    """
    k = float(space.k)
    one = np.ones(m)
    if space.name == "none":
        return None
    if space.name == "bi":
        kj = space.bounds(m)
        return BoundSpec([], kj, [], one / kj, [])
    if space.name == "bsi":
        kj = space.bounds(m)
        s = layout.add("s", 1).start
        col = np.full(m, s)
        return BoundSpec([(col, kj)], 0 * one, [(col, one / kj)], 0 * one,
                         [(np.array([s]), np.array([-1.0]), np.array([-space.min_scale]))])
    if space.name in ("bcd", "eqc"):
        g = layout.add("gamma", m)
        gcols = np.arange(g.start, g.stop)
        up = [(gcols, k * one)]
        ineq = [(gcols, -one, -space.min_scale * one)]
        if space.name == "eqc":
            t = layout.add("tau", 1).start
            up.append((np.full(m, t), one))
            ineq.append((np.array([t]), np.array([-1.0]), np.array([-space.tau_floor])))
        return BoundSpec(up, 0 * one, [(gcols, one)], 0 * one, ineq)
    raise AssertionError(space.name)
