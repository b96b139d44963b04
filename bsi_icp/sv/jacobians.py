"""Jacobians of a simplicial map on plain arrays ``V (n, 3)``, ``T (m, 4)``.

For tet j with vertices (v0, v1, v2, v3) and images (u0, u1, u2, u3), the affine map
Φ|_j(x) = A_j x + δ_j satisfies A_j D_j = E_j with D_j = [v1−v0, v2−v0, v3−v0] and
E_j = [u1−u0, u2−u0, u3−u0], i.e. A_j = E_j D_j⁻¹. This is eq. (13): multiplying by the
centering matrix removes δ_j the same way.

The operator ``B (9m, 3n)`` gives vec(A) = B @ U.ravel() (row-major vec, U (n, 3) raveled
row-major): the coefficient of u_{k}[a] in A_j[a, b] is (D_j⁻¹)[k−1, b] for k = 1..3 and
−Σ_k (D_j⁻¹)[k, b] for k = 0.

:class:`TetOperators` names what the energies and problems of this layer read from a mesh;
:class:`bsi_icp.mesh.tetmesh.TetMesh` provides it.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np
import scipy.sparse as sp


class TetOperators(Protocol):
    """A tet mesh as the solver layer sees it (all arrays are of the rest mesh)."""

    V: np.ndarray                 # (n, 3)
    T: np.ndarray                 # (m, 4), positively oriented
    n: int
    m: int
    volumes: np.ndarray           # (m,), normalized |t_j| (sum to 1)
    B: sp.csr_matrix              # (9m, 3n), vec(A_j) = (B @ U.ravel())[9j : 9j+9]
    face_adjacency: np.ndarray    # (p, 2), tets sharing a face

    def jacobians(self, U: np.ndarray) -> np.ndarray:
        """A_j for a map U (n, 3): ``(m, 3, 3)``."""
        ...


def signed_volumes(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """Signed volumes det[v1−v0, v2−v0, v3−v0] / 6, ``(m,)``."""
    return np.linalg.det(edge_matrices(V, T)) / 6.0


def edge_matrices(V: np.ndarray, T: np.ndarray) -> np.ndarray:
    """[v1−v0, v2−v0, v3−v0] as columns, ``(m, 3, 3)``."""
    P = V[T]  # (m, 4, 3)
    return np.transpose(P[:, 1:, :] - P[:, :1, :], (0, 2, 1))


def jacobian_operator(Dinv: np.ndarray, T: np.ndarray, n: int) -> sp.csr_matrix:
    """Sparse ``B (9m, 3n)`` with vec(A_j) = B U.ravel(); see the module docstring."""
    m = len(T)
    coef = np.empty((m, 4, 3))  # coefficient of vertex k on column b
    coef[:, 1:, :] = Dinv
    coef[:, 0, :] = -Dinv.sum(axis=1)
    j, a, b, k = np.meshgrid(np.arange(m), np.arange(3), np.arange(3), np.arange(4), indexing="ij")
    rows = 9 * j + 3 * a + b
    cols = 3 * T[j, k] + a
    vals = coef[j, k, b]
    return sp.csr_matrix((vals.ravel(), (rows.ravel(), cols.ravel())), shape=(9 * m, 3 * n))
