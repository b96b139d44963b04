"""The certificate of a cage map, recomputed from arrays or from the files a run wrote.

A map of the rest cage (CV, CT) to U is certified for a bound when every tet j, with
A_j its Jacobian and σ1 ≥ σ2 ≥ σ3 the singular values, has det A_j > 0 and

    scaled isometric (bsi; bi is s = 1):   σ1 ≤ k·s·(1 + tol)  and  σ3 ≥ (s/k)·(1 − tol),
                                           i.e. max(σ1/s, s/σ3) ≤ k up to tol;
    conformal (bcd):                       σ1/σ3 ≤ k·(1 + tol);
    injective (eqc, which minimizes k):    det A_j > 0;
    none (no bound claimed):               det A_j > 0 is measured, and not enforced.

``tol`` (default 1e-6, relative) is far above the solvers' own 1e-9 and far below any
distortion that matters. The surface measures of a deformed surface (source vertices P with
triangles F, deformed vertices Q):

    coverage                fraction of P that lie in a certified tet of the rest cage
                            (barycentrics ≥ −1e-10) and whose deformed position is that tet's
                            image, |Σ λ_i U_i − Q_p| ≤ 1e-5 × diag(Q);
    surface_folds           triangles folded on Q and not on P (mesh.folds);
    self_intersections_new  triangle pairs intersecting on Q and not on P (mesh.intersections);
    normals_reversed        triangles whose normal turned by more than 90° from its rest normal
                            (metrics.triangle_flips): rotation, not folding.

A certificate that needs every vertex covered fails when coverage < 1. Folds and
self-intersections are measured, not part of the guarantee.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from . import metrics

BOUNDS = ("scaled_isometric", "conformal", "injective", "none")


@dataclass(frozen=True)
class Bound:
    """The claimed bound: ``kind`` in BOUNDS, ``k`` and the global scale ``s`` (scaled isometric)."""

    kind: str
    k: float | None = None
    s: float | None = None


@dataclass(frozen=True)
class Certificate:
    """What holds for a map (module docstring); ``reason`` says in one line why not, if not."""

    certified: bool
    reason: str | None
    bound: str
    k: float | None
    scale: float | None
    tol: float
    tets: int
    flipped_tets: int
    violating_tets: int
    max_distortion: float
    coverage: float | None = None
    uncovered: int | None = None
    surface_folds: int | None = None
    self_intersections_new: int | None = None
    normals_reversed: int | None = None

    def as_dict(self) -> dict:
        return asdict(self)

    def line(self) -> str:
        """One line: ``certified: 0 flipped tets, scaled distortion ≤ 2 (max 2, s = 1.12),
        coverage 100 %, 0 folds, ...`` or ``NOT certified (<reason>): ...``."""
        parts = [f"{self.flipped_tets} flipped tets"]
        rel = "≤" if self.violating_tets == 0 else "above"
        if self.bound == "scaled_isometric":
            parts.append(f"scaled distortion {rel} {self.k:g} (max {self.max_distortion:.4g}, s = {self.scale:.4g})")
        elif self.bound == "conformal":
            parts.append(f"conformal distortion {rel} {self.k:g} (max {self.max_distortion:.4g})")
        if self.coverage is not None:
            parts.append(f"coverage {100 * self.coverage:.4g} %")
        if self.surface_folds is not None:
            parts.append(f"{self.surface_folds} folds")
        if self.self_intersections_new is not None:
            parts.append(f"{self.self_intersections_new} new self-intersections (measured, not bounded)")
        head = "certified" if self.certified else f"NOT certified ({self.reason})"
        return f"{head}: " + ", ".join(parts)


def tet_check(CV: np.ndarray, CT: np.ndarray, U: np.ndarray, bound: Bound, tol: float = 1e-6
              ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per tet ``(m,)``: certified mask, distortion of the bound's kind (inf where flipped),
    flipped mask. Jacobians A_j = E_j(U) E_j(CV)⁻¹ with E the edge matrices."""
    from .sv.jacobians import edge_matrices

    E0 = edge_matrices(np.asarray(CV, float), CT)
    A = edge_matrices(np.asarray(U, float), CT) @ np.linalg.inv(E0)
    sig = metrics.singular_values(A)
    s1, s3 = sig[:, 0], sig[:, -1]
    flipped = np.linalg.det(A) <= 0
    with np.errstate(divide="ignore", invalid="ignore"):
        if bound.kind == "scaled_isometric":
            s = float(bound.s)
            dist = np.maximum(s1 / s, s / np.where(s3 > 0, s3, np.nan))
            ok = (s1 <= bound.k * s * (1 + tol)) & (s3 >= s / bound.k * (1 - tol))
        elif bound.kind == "conformal":
            dist = s1 / np.where(s3 > 0, s3, np.nan)
            ok = dist <= bound.k * (1 + tol)
        elif bound.kind in ("injective", "none"):
            dist = np.maximum(s1, 1.0 / np.where(s3 > 0, s3, np.nan))
            ok = np.ones(len(CT), bool)
        else:
            raise ValueError(f"unknown bound kind {bound.kind!r}; one of {BOUNDS}")
    dist = np.where(flipped | ~np.isfinite(dist), np.inf, dist)
    return ok & ~flipped, dist, flipped


def coverage_mask(CV: np.ndarray, CT: np.ndarray, U: np.ndarray, tet_ok: np.ndarray, P: np.ndarray,
                  Q: np.ndarray) -> np.ndarray:
    """Mask ``(len(P),)`` of the points covered (module docstring): in a certified rest tet,
    and deformed to that tet's image of them."""
    from .mesh.embedding import locate

    tet, bary = locate(CV, CT, P, tol=1e-10)
    inside = tet >= 0
    img = np.einsum("pk,pkd->pd", bary, np.asarray(U, float)[CT[np.maximum(tet, 0)]])
    diag = metrics.bbox_diagonal(Q) if len(Q) else 1.0
    close = np.linalg.norm(img - Q, axis=1) <= 1e-5 * diag
    return inside & tet_ok[np.maximum(tet, 0)] & close


def certify(CV: np.ndarray, CT: np.ndarray, U: np.ndarray, bound: Bound, P: np.ndarray | None = None,
            Q: np.ndarray | None = None, F: np.ndarray | None = None, require_coverage: bool = True,
            self_intersections: bool = True, tol: float = 1e-6, solver_certified: bool | None = None
            ) -> Certificate:
    """The certificate of the cage map CV → U for ``bound``, and of the deformed surface
    ``Q (n, 3)`` of the source ``P (n, 3)`` (in the rest cage's frame) with triangles ``F``.

    Parameters
    ----------
    CV, CT, U : (n_c, 3), (m, 4), (n_c, 3)
        Rest cage, its tets, deformed cage.
    bound : Bound
        The claimed bound.
    P, Q, F : optional
        Source vertices in the rest cage's frame, deformed vertices, triangles; without them
        only the tets are certified.
    require_coverage : bool
        A point outside the certified tets fails the certificate (False: it is only reported).
    self_intersections : bool
        Also count the new self-intersections (about a second on 20k triangles).
    tol : float
        Relative tolerance on the bound.
    solver_certified : bool or None
        The solver's own verdict on its last step; False fails the certificate whatever the
        measures say (None: not reported).
    """
    CT = np.asarray(CT, np.int64)
    ok, dist, flipped = tet_check(CV, CT, U, bound, tol)
    reasons = ["the solver did not certify its last step"] if solver_certified is False else []
    if flipped.any() and bound.kind != "none":
        reasons.append(f"{int(flipped.sum())} flipped tets")
    bad = int((~ok & ~flipped).sum())
    if bad and bound.kind not in ("injective", "none"):
        reasons.append(f"{bad} tets over the bound k = {bound.k:g}")
    cov = unc = folds_n = inter = rev = None
    if P is not None and Q is not None:
        P, Q = np.asarray(P, float), np.asarray(Q, float)
        covered = coverage_mask(CV, CT, U, ok, P, Q)
        cov, unc = float(covered.mean()), int((~covered).sum())
        if unc and require_coverage:
            reasons.append(f"{unc} of {len(P)} surface vertices outside the certified tets")
        if F is not None and len(F):
            from .mesh import folds, intersections

            F = np.asarray(F, np.int64)
            folds_n = folds.surface_folds(P, Q, F)
            rev = int(metrics.triangle_flips(P, Q, F).sum())
            if self_intersections:
                inter = intersections.self_intersections_new(P, Q, F)
    return Certificate(certified=not reasons, reason="; ".join(reasons) or None, bound=bound.kind,
                       k=None if bound.k is None else float(bound.k),
                       scale=None if bound.s is None else float(bound.s), tol=tol, tets=len(CT),
                       flipped_tets=int(flipped.sum()), violating_tets=bad,
                       max_distortion=float(np.max(dist)) if len(dist) else 0.0, coverage=cov, uncovered=unc,
                       surface_folds=folds_n, self_intersections_new=inter, normals_reversed=rev)


def certify_files(rest_cage: Path, deformed_cage: Path, bound: Bound, source: Path | tuple | None = None,
                  source_cage: Path | None = None, deformed_surface: Path | None = None,
                  require_coverage: bool = True, tol: float = 1e-6, solver_certified: bool | None = None
                  ) -> Certificate:
    """:func:`certify` on what a run wrote: the rest and deformed cages (tet meshes with the
    same tets), and optionally the source surface (a file, or ``(V, F)`` for a source given
    as arrays), the rest cage in the source's frame (where
    the source vertices are located) and the deformed surface."""
    from .errors import MeshError
    from .mesh.io import load_surface, load_tetmesh

    CV, CT = load_tetmesh(rest_cage)
    U, CT2 = load_tetmesh(deformed_cage)
    if CT.shape != CT2.shape or not np.array_equal(CT, CT2):
        raise MeshError(f"{deformed_cage}: its tets are not those of {rest_cage}")
    P = Q = F = None
    if source is not None and deformed_surface is not None:
        P, F = (np.asarray(source[0], float), np.asarray(source[1], np.int64)) if isinstance(source, tuple) \
            else (lambda S: (S.V, S.F))(load_surface(source))
        Q = load_surface(deformed_surface).V
        if len(P) != len(Q):
            raise MeshError(f"{deformed_surface}: {len(Q)} vertices, the source has {len(P)}")
        if source_cage is not None:
            CS, CT3 = load_tetmesh(source_cage)
            if not np.array_equal(CT, CT3):
                raise MeshError(f"{source_cage}: its tets are not those of {rest_cage}")
            # the alignment (source frame → rest cage frame) is the affine map between the two
            # cages: exact for the similarity that was applied
            M, *_ = np.linalg.lstsq(np.c_[CS, np.ones(len(CS))], CV, rcond=None)
            P = np.c_[P, np.ones(len(P))] @ M
    return certify(CV, CT, U, bound, P, Q, F, require_coverage=require_coverage, tol=tol,
                   solver_certified=solver_certified)
