"""TetMesh: a validated, positively oriented tet mesh with its cached operators.

The maths on plain arrays (edge matrices, signed volumes, the Jacobian operator ``B``) is in
:mod:`bsi_icp.sv.jacobians`; the solver layer takes any object with the attributes of
:class:`bsi_icp.sv.jacobians.TetOperators`, which this class has.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
import scipy.sparse as sp

from ..errors import MeshError
from ..sv.jacobians import edge_matrices, jacobian_operator, signed_volumes
from .rows import single_rows


@dataclass
class TetMesh:
    """A tetrahedral mesh ``V (n, 3) float``, ``T (m, 4) int`` (positively oriented on build)."""

    V: np.ndarray
    T: np.ndarray

    def __post_init__(self):
        self.V = np.ascontiguousarray(self.V, dtype=float)
        self.T = np.ascontiguousarray(self.T, dtype=np.int64)
        if self.V.ndim != 2 or self.V.shape[1] != 3 or len(self.V) == 0:
            raise MeshError(f"tet mesh needs vertices of shape (n, 3), got {self.V.shape}")
        if self.T.ndim != 2 or self.T.shape[1] != 4 or len(self.T) == 0:
            raise MeshError(f"tet mesh needs tetrahedra of shape (m, 4), got {self.T.shape}")
        if not np.all(np.isfinite(self.V)):
            bad = int(np.flatnonzero(~np.isfinite(self.V).all(axis=1))[0])
            raise MeshError(f"vertex {bad} has a NaN or infinite coordinate")
        if self.T.min() < 0 or self.T.max() >= len(self.V):
            bad = int(np.flatnonzero((self.T < 0).any(1) | (self.T >= len(self.V)).any(1))[0])
            raise MeshError(f"tet {bad} indexes a vertex outside 0..{len(self.V) - 1}")
        vol = signed_volumes(self.V, self.T)
        scale = np.ptp(self.V, axis=0).max() ** 3
        tiny = np.abs(vol) <= 1e-12 * scale
        if tiny.any():
            bad = np.flatnonzero(tiny)
            raise MeshError(f"{len(bad)} degenerate (zero-volume) tets, first is tet {int(bad[0])} "
                            f"with vertices {self.T[bad[0]].tolist()}; remove or remesh them")
        neg = vol < 0
        if neg.any():  # orient every tet positively so that det A = 1 at rest
            self.T[neg] = self.T[neg][:, [1, 0, 2, 3]]

    @property
    def n(self) -> int:
        return len(self.V)

    @property
    def m(self) -> int:
        return len(self.T)

    @cached_property
    def volumes(self) -> np.ndarray:
        """Normalized volumes |t_j| (sum to 1), ``(m,)``."""
        v = signed_volumes(self.V, self.T)
        return v / v.sum()

    @cached_property
    def total_volume(self) -> float:
        return float(signed_volumes(self.V, self.T).sum())

    @cached_property
    def Dinv(self) -> np.ndarray:
        """Inverse rest edge matrices D_j⁻¹, ``(m, 3, 3)``."""
        D = edge_matrices(self.V, self.T)
        return np.linalg.inv(D)

    @cached_property
    def B(self) -> sp.csr_matrix:
        """Jacobian operator ``(9m, 3n)``: vec(A_j) = (B @ U.ravel())[9j : 9j+9]."""
        return jacobian_operator(self.Dinv, self.T, self.n)

    @cached_property
    def face_adjacency(self) -> np.ndarray:
        """Pairs (i, j), i < j, of tets that share a face, ``(p, 2)``."""
        return face_adjacency(self.T)

    @cached_property
    def boundary_faces(self) -> np.ndarray:
        """Faces that belong to one tet only, oriented outward, ``(f, 3)``."""
        return boundary_faces(self.T)

    def jacobians(self, U: np.ndarray) -> np.ndarray:
        """A_j for a map U (n, 3): ``(m, 3, 3)``."""
        E = edge_matrices(np.asarray(U, dtype=float), self.T)
        return E @ self.Dinv


_FACES = np.array([[1, 2, 3], [0, 3, 2], [0, 1, 3], [0, 2, 1]])  # outward for positive tets


def _all_faces(T: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    F = T[:, _FACES].reshape(-1, 3)
    owner = np.repeat(np.arange(len(T)), 4)
    return F, owner


def face_adjacency(T: np.ndarray) -> np.ndarray:
    """Pairs of tets sharing a face, ``(p, 2)`` with i < j, sorted."""
    F, owner = _all_faces(T)
    key = np.sort(F, axis=1)
    order = np.lexsort(key.T[::-1])
    key, owner = key[order], owner[order]
    same = np.all(key[1:] == key[:-1], axis=1)
    pairs = np.stack([owner[:-1][same], owner[1:][same]], axis=1)
    pairs.sort(axis=1)
    return pairs[np.lexsort(pairs.T[::-1])]


def boundary_face_owners(T: np.ndarray, V: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Faces of ``T (m, 4)`` that belong to one tet only: ``F (f, 3)`` and their tet ``owner (f,)``.

    Faces are ordered so that their normal points away from the owner's fourth vertex in ``V``
    (out of the mesh); without ``V`` in the order that is outward for positively oriented tets.
    """
    T = np.asarray(T, dtype=np.int64)
    F, owner = _all_faces(T)
    opposite = T.reshape(-1)  # face i of a tet is opposite its local vertex i
    once = single_rows(np.sort(F, axis=1))
    F, owner, opposite = F[once], owner[once], opposite[once]
    if V is not None:
        V = np.asarray(V, dtype=float)
        n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
        inward = np.sum(n * (V[opposite] - V[F[:, 0]]), axis=1) > 0
        F[inward] = F[inward][:, [0, 2, 1]]
    return F, owner


def boundary_faces(T: np.ndarray) -> np.ndarray:
    """Faces used by exactly one tet, ``(f, 3)``, outward for positively oriented tets."""
    return boundary_face_owners(T)[0]
