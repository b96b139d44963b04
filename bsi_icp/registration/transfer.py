"""The registration map and its exact inverse, applied to any points (``bsi-icp apply``).

A registration is Φ = φ ∘ A: the similarity ``A (4, 4)`` (source frame → rest-cage frame),
then the cage map φ, affine on each tet. For the rest tet j with vertices x_0..x_3 and
deformed vertices u_0..u_3, a point x with barycentrics λ in tet j (λ_{1..3} = D_j⁻¹ (x − x_0),
D_j = [x_1−x_0, x_2−x_0, x_3−x_0], λ_0 = 1 − Σλ) maps to φ(x) = Σ_k λ_k u_k.

The bsi map is injective on every tet (det A_j > 0), so y in deformed tet j has unique
barycentrics there, and φ⁻¹(y) = Σ_k λ_k x_k with λ computed in the deformed tet; then A⁻¹.
Where the deformed cage overlaps itself (globally, which per-tet injectivity does not rule
out) a point lies in several deformed tets and the one it is deepest in is used.

Points outside the (rest or deformed) cage follow a policy:

* ``error``: an InputError naming how many points fall outside;
* ``extrapolate``: the affine map of the nearest tet (its barycentrics, some negative); the
  points are flagged in :attr:`MappedPoints.outside`;
* ``mls`` (forward only): the moving-least-squares extension that ``register`` gives the
  source vertices outside the cage (mesh.embedding.mls_embedding), so that the written
  deformed source is reproduced; flagged too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import InputError

OUTSIDE_POLICIES = ("error", "extrapolate", "mls")


@dataclass(frozen=True)
class MappedPoints:
    """Mapped ``points (n, 3)``; ``outside (n,)`` True where a point lies in no cage tet (its
    image is extrapolated); ``tet (n,)`` the tet whose affine map was applied (−1: MLS)."""

    points: np.ndarray
    outside: np.ndarray
    tet: np.ndarray


def apply_similarity(M: np.ndarray, P: np.ndarray) -> np.ndarray:
    """``P (n, 3)`` mapped by the affine ``M (4, 4)``: P M[:3, :3]ᵀ + M[:3, 3]."""
    return P @ M[:3, :3].T + M[:3, 3]


def check_points(P, what: str = "points") -> np.ndarray:
    """``P`` as a float ``(n, 3)`` array; InputError for another shape or a non-finite value."""
    P = np.asarray(P, dtype=float)
    if P.ndim == 1 and P.shape == (3,):
        P = P[None, :]
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"{what}: expected an (n, 3) array of coordinates, got shape {P.shape}")
    bad = ~np.isfinite(P).all(axis=1)
    if bad.any():
        raise InputError(f"{what}: {int(bad.sum())} points have NaN or infinite coordinates, "
                         f"first is point {int(np.flatnonzero(bad)[0])}")
    return np.ascontiguousarray(P)


def barycentrics(V: np.ndarray, T: np.ndarray, tet: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Barycentrics ``(n, 4)`` of ``P (n, 3)`` in the tets ``tet (n,)`` of (V, T), unclamped
    (negative outside the tet): the affine coordinates that extend the tet's map."""
    X = V[T[tet]]
    D = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    lam = np.linalg.solve(D, (P - X[:, 0])[..., None])[..., 0]
    return np.concatenate([1.0 - lam.sum(axis=1, keepdims=True), lam], axis=1)


def nearest_tets(V: np.ndarray, T: np.ndarray, P: np.ndarray) -> np.ndarray:
    """For points outside the tet mesh, the tet nearest to each ``(n,)``: the owner of the
    boundary face nearest to it (the nearest point of the mesh lies on its boundary)."""
    from ..mesh.closest import SurfaceIndex
    from ..mesh.tetmesh import boundary_face_owners

    F, owner = boundary_face_owners(T)
    return owner[SurfaceIndex(V, F).query(P).face]


@dataclass(frozen=True)
class CageMap:
    """Φ = φ ∘ A of the module doc. ``rest (n_c, 3)`` the rest cage (rest-cage frame: the
    aligned source's), ``deformed (n_c, 3)`` the deformed cage (target frame), ``tets (m, 4)``,
    ``alignment (4, 4)`` source frame → rest-cage frame."""

    rest: np.ndarray
    deformed: np.ndarray
    tets: np.ndarray
    alignment: np.ndarray

    def forward(self, P, outside: str = "error") -> MappedPoints:
        """Source-frame points ``P (n, 3)`` to the target frame."""
        _check_policy(outside)
        P = check_points(P)
        X = apply_similarity(np.asarray(self.alignment, float), P)
        return self._map(self.rest, self.deformed, X, outside, "rest")

    def backward(self, Q, outside: str = "error") -> MappedPoints:
        """Target-frame points ``Q (n, 3)`` to the source frame (the exact inverse)."""
        _check_policy(outside)
        if outside == "mls":
            raise InputError("--outside mls has no exact inverse; use error or extrapolate with --inverse")
        Q = check_points(Q)
        got = self._map(self.deformed, self.rest, Q, outside, "deformed")
        Minv = np.linalg.inv(np.asarray(self.alignment, float))
        return MappedPoints(apply_similarity(Minv, got.points), got.outside, got.tet)

    def _map(self, A: np.ndarray, B: np.ndarray, X: np.ndarray, outside: str, cage: str) -> MappedPoints:
        """The piecewise-affine map from cage positions A to B (same tets) at ``X (n, 3)``."""
        from ..mesh.embedding import locate, mls_embedding

        T = np.asarray(self.tets, dtype=np.int64)
        tet, lam = locate(A, T, X)
        out = tet < 0
        n_out = int(out.sum())
        if n_out and outside == "error":
            i = int(np.flatnonzero(out)[0])
            how = "extrapolate (the nearest tet's map)" + (" or mls (as register maps them)" if cage == "rest" else "")
            raise InputError(f"{n_out} of {len(X)} points lie outside the {cage} cage (first is point {i}); "
                             f"use --outside {how}")
        Y = np.empty_like(X)
        if n_out and outside == "mls":
            Y[out] = mls_embedding(A, T, X[out]) @ B
        elif n_out:
            tet[out] = nearest_tets(A, T, X[out])
            lam[out] = barycentrics(A, T, tet[out], X[out])
        affine = tet >= 0
        Y[affine] = np.einsum("nk,nkd->nd", lam[affine], B[T[tet[affine]]])
        return MappedPoints(Y, out, tet)


def _check_policy(outside: str) -> None:
    if outside not in OUTSIDE_POLICIES:
        raise InputError(f"--outside: expected one of {', '.join(OUTSIDE_POLICIES)}, got {outside!r}")
