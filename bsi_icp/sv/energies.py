"""Energies of simplicial maps as quadratics in U (paper §6.1), volume weighted.

With A_j = A_j(U) from the Jacobian operator B and normalized volumes |t_j|:

    arap(U; R)   = Σ_j |t_j| ‖A_j − R_j‖²_F            (rotations fixed for a round)
    aaap(U)      = Σ_{t_i ∼ t_j} (|t_i| + |t_j|) ‖A_i − A_j‖²_F     (face neighbours)
    dirichlet(U) = Σ_j |t_j| ‖A_j‖²_F
    positional   = Σ_i w_i ‖u_i − p_i‖²

Each function returns a :class:`~bsi_icp.sv.step.Quadratic` over the 3n unknowns
U.ravel(); the functionals written in the bound variables (lscm, l1cm, eqc) live in
:mod:`bsi_icp.sv.problem`, which owns the layout of the extra unknowns.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp

from .step import Quadratic
from .jacobians import TetOperators

ENERGIES = ("arap", "aaap", "dirichlet", "lscm", "l1cm", "eqc")


def block_weights(mesh: TetOperators) -> np.ndarray:
    """|t_j| repeated for the 9 entries of each A_j, ``(9m,)``."""
    return np.repeat(mesh.volumes, 9)


def arap(mesh: TetOperators, R: np.ndarray) -> Quadratic:
    """Σ_j |t_j| ‖A_j − R_j‖²_F for fixed ``R (m, 3, 3)``."""
    return Quadratic.least_squares(mesh.B, np.asarray(R, dtype=float).reshape(-1), block_weights(mesh))


def arap_linear_term(mesh: TetOperators, R: np.ndarray) -> tuple[np.ndarray, float]:
    """The R-dependent part (q, c) of :func:`arap`; its P is ``dirichlet(mesh).P``."""
    w = block_weights(mesh)
    r = np.asarray(R, dtype=float).reshape(-1)
    return -2.0 * (mesh.B.T @ (w * r)), float(r @ (w * r))


def dirichlet(mesh: TetOperators) -> Quadratic:
    """Σ_j |t_j| ‖A_j‖²_F."""
    return _cached(mesh, "dirichlet",
                   lambda: Quadratic.least_squares(mesh.B, np.zeros(9 * mesh.m), block_weights(mesh)))


def aaap_operator(mesh: TetOperators) -> tuple[sp.csr_matrix, np.ndarray]:
    """Difference operator ``D (9p, 9m)`` over face-adjacent pairs and weights ``(9p,)``."""
    pairs = mesh.face_adjacency
    p = len(pairs)
    rows = np.arange(9 * p)
    ci = (9 * pairs[:, 0, None] + np.arange(9)).ravel()
    cj = (9 * pairs[:, 1, None] + np.arange(9)).ravel()
    D = sp.csr_matrix((np.r_[np.ones(9 * p), -np.ones(9 * p)], (np.r_[rows, rows], np.r_[ci, cj])),
                      shape=(9 * p, 9 * mesh.m))
    w = np.repeat(mesh.volumes[pairs[:, 0]] + mesh.volumes[pairs[:, 1]], 9)
    return D, w


def _cached(mesh: TetOperators, name: str, make):
    """Energies depend only on the rest mesh: compute each once per mesh (ICP rebuilds rounds)."""
    cache = mesh.__dict__.setdefault("_energy_cache", {})
    if name not in cache:
        cache[name] = make()
    return cache[name]


def aaap(mesh: TetOperators) -> Quadratic:
    """Σ_{t_i ∼ t_j} (|t_i| + |t_j|) ‖A_i − A_j‖²_F."""
    def make():
        D, w = aaap_operator(mesh)
        return Quadratic.least_squares(D @ mesh.B, np.zeros(D.shape[0]), w)
    return _cached(mesh, "aaap", make)


def positional(n: int, idx: np.ndarray, targets: np.ndarray, weight: float | np.ndarray = 1.0) -> Quadratic:
    """Σ_i w_i ‖u_{idx_i} − p_i‖² over U (n, 3)."""
    S = selection(n, idx)
    w = np.repeat(np.broadcast_to(np.asarray(weight, dtype=float), (len(idx),)), 3)
    return Quadratic.least_squares(S, np.asarray(targets, dtype=float).reshape(-1), w)


def selection(n: int, idx: np.ndarray) -> sp.csr_matrix:
    """Rows picking the coordinates of vertices ``idx`` from U.ravel(): ``(3k, 3n)``."""
    idx = np.asarray(idx, dtype=np.int64)
    cols = (3 * idx[:, None] + np.arange(3)).ravel()
    return sp.csr_matrix((np.ones(len(cols)), (np.arange(len(cols)), cols)), shape=(len(cols), 3 * n))
