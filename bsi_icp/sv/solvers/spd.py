"""Sparse symmetric positive definite factorizations with the symbolic analysis done once.

The interior point's Newton matrix K (N×N, the cage's vertex adjacency) keeps its pattern for a
whole solve and changes its values every iteration. Three backends, the first one installed
being the default (``BSI_ICP_SPD`` = pardiso, cholmod or superlu picks one):

- ``pardiso``: oneMKL PARDISO's supernodal Cholesky (:mod:`.pardiso`, extra ``mkl``);
- ``cholmod``: CHOLMOD's supernodal Cholesky through scikit-sparse, on the system's OpenBLAS
  (extra ``fast``);
- ``superlu``: scipy's SuperLU in symmetric mode, always there.

Each analyses the pattern once (fill-reducing ordering, supernodes) and refactors the values;
PARDISO is the fastest of the three (docs/benchmarks.md, "Factorization").

    f = SPDFactor(K)          # analyse and factor
    f.refactor(K2)            # same pattern, new values
    y = f.solve(r)            # K2 y = r,  r (N,) or (N, k)

CHOLMOD reads only the lower triangle of K (scikit-sparse hands it over as symmetric, lower
stored); ``SPDFactor(tril(K), lower=True)`` takes just that triangle, which halves what the
caller assembles and spares the copy CHOLMOD otherwise makes of the full matrix. SuperLU is given the full matrix rebuilt from the triangle.
"""

from __future__ import annotations

import functools
import os
import warnings

import numpy as np
import scipy.sparse as sp
import scipy.sparse.linalg as sla

# OpenBLAS's worker threads (CHOLMOD's BLAS) busy-wait 2^28 cycles (~0.1 s) after each call
# before sleeping, and so slow the interior point's compiled block kernels that run right after
# each factorization on the same cores; 2^22 cycles (~2 ms) still keeps them awake between the
# factorization's own BLAS calls (docs/solver.md, "Factorization backends"). Read once, when
# CHOLMOD's OpenBLAS is loaded (the import below); a value set by the user is kept.
os.environ.setdefault("OPENBLAS_THREAD_TIMEOUT", "22")

try:  # optional: the extra ``fast`` (needs SuiteSparse's CHOLMOD; see scripts/setup_system.sh)
    from sksparse.cholmod import CholmodError, CholmodNotPositiveDefiniteError, analyze
    from sksparse.cholmod import CholmodWarning
except ImportError:  # pragma: no cover - exercised where scikit-sparse is absent
    analyze = None
    CholmodError = CholmodNotPositiveDefiniteError = CholmodWarning = RuntimeError

_BACKENDS = ("pardiso", "cholmod", "superlu")


@functools.cache
def default_backend() -> str:
    """The backend SPDFactor uses when none is named: ``BSI_ICP_SPD`` if set, else PARDISO when
    MKL loads, else CHOLMOD when scikit-sparse is installed, else SuperLU. Loading MKL takes
    about 0.2 s, on the first factorization rather than at import."""
    want = os.environ.get("BSI_ICP_SPD", "").strip().lower()
    if want:
        if want not in _BACKENDS:
            from ...errors import ConfigError

            raise ConfigError(f"BSI_ICP_SPD={want!r}: choose one of {', '.join(_BACKENDS)}")
        return want
    from . import pardiso

    if pardiso.library() is not None:
        return "pardiso"
    return "cholmod" if analyze is not None else "superlu"


class NotPositiveDefinite(np.linalg.LinAlgError):
    """The matrix handed to :class:`SPDFactor` is not (numerically) positive definite."""


def _with_diagonal(L: sp.csc_matrix) -> sp.csc_matrix:
    """A lower triangle in CSC with sorted indices and every diagonal entry stored (PARDISO
    needs them; an absent one becomes an explicit zero)."""
    L = sp.csc_matrix(L)
    L.sort_indices()
    n = L.shape[0]
    has = np.zeros(n, dtype=bool)
    nonempty = np.flatnonzero(np.diff(L.indptr) > 0)
    has[nonempty] = L.indices[L.indptr[nonempty]] == nonempty   # a column's first row is its diagonal
    if has.all():
        return L
    C = L.tocoo()
    miss = np.flatnonzero(~has)
    out = sp.csc_matrix((np.r_[C.data, np.zeros(len(miss))], (np.r_[C.row, miss], np.r_[C.col, miss])),
                        shape=L.shape)
    out.sort_indices()
    return out


def least_fill(L: sp.csc_matrix):
    """PARDISO's analysis of the lower triangle ``L`` (CSC) under METIS and under AMD; returns
    the :class:`.pardiso.PardisoFactor` whose factor has fewer nonzeros (METIS on a tie).
    Nested dissection fills less on compact cages, AMD on a body's thin limbs: on the solid cage
    of the jump source (7 992 tets) AMD's factor has 14 % fewer nonzeros and refactors in 25 ms
    against 38 ms (``scripts/bench_ordering.py``). The nonzeros rather than the flops, because
    factors of these sizes run at the speed of their memory traffic."""
    from .pardiso import PardisoFactor

    metis = PardisoFactor(L, ordering="metis")
    amd = PardisoFactor(L, ordering="amd")
    return metis if metis.nnz <= amd.nnz else amd


class SPDFactor:
    """Cholesky K = LLᵀ (PARDISO or CHOLMOD, supernodal, ordering analysed once) or SuperLU LU.

    ``backend``: "pardiso", "cholmod", "superlu" or None (:func:`default_backend`).
    ``ordering``: the fill-reducing ordering ("metis" or "amd"; CHOLMOD takes its other names
    too). None takes AMD below ``PARDISO_METIS_MIN`` unknowns with PARDISO; from there up
    PARDISO analyses the pattern under both and keeps the ordering whose factor has fewer
    nonzeros (:func:`least_fill`; ``ordering`` then records which): nested dissection fills
    less on compact cages, AMD on the thin limbs of a body's (docs/solver.md, "Factorization
    backends"). CHOLMOD takes METIS (nested dissection) from ``METIS_MIN`` unknowns up, AMD
    below."""

    METIS_MIN = 2000
    PARDISO_METIS_MIN = 5000

    def __init__(self, K: sp.spmatrix, backend: str | None = None, ordering: str | None = None,
                 lower: bool = False):
        self.backend = backend or default_backend()
        self.lower = lower  # K holds only its lower triangle (the upper is its transpose)
        if self.backend == "cholmod" and analyze is None:
            raise ImportError("scikit-sparse is not installed: pip install 'bsi-icp[fast]'")
        self._chol = None
        self.ordering = None
        K = sp.csc_matrix(K)
        if self.backend == "pardiso":
            from .pardiso import PardisoFactor

            # the analysis; refactor below factors
            if ordering is None and K.shape[0] >= self.PARDISO_METIS_MIN:
                self._chol = least_fill(self._lower(K))
            else:
                self._chol = PardisoFactor(self._lower(K), ordering=ordering or "amd")
            self.ordering = self._chol.ordering
        if self.backend == "cholmod":
            if ordering is None:
                ordering = "metis" if K.shape[0] >= self.METIS_MIN else "amd"
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", CholmodWarning)
                try:
                    self._chol = analyze(K, mode="supernodal", ordering_method=ordering)
                except CholmodError:  # a CHOLMOD built without METIS
                    ordering = "amd"
                    self._chol = analyze(K, mode="supernodal", ordering_method=ordering)
            self.ordering = ordering
        self.refactor(K)

    def refactor(self, K: sp.spmatrix) -> "SPDFactor":
        """Factor new values on the pattern of the matrix this factor was made with."""
        K = sp.csc_matrix(K)
        if self.backend == "pardiso":
            from .pardiso import PardisoError

            try:
                self._chol.refactor(self._lower(K))
            except PardisoError as e:
                if e.code in (-4, -7):
                    raise NotPositiveDefinite(str(e)) from e
                raise
        elif self.backend == "cholmod":
            # CHOLMOD reads the lower triangle of K only: a full K and its tril factor alike
            try:
                with warnings.catch_warnings():
                    warnings.simplefilter("error", CholmodWarning)  # CHOLMOD warns on a zero pivot
                    self._chol.cholesky_inplace(K)
            except (CholmodNotPositiveDefiniteError, CholmodWarning, CholmodError) as e:
                raise NotPositiveDefinite(str(e)) from e
        else:
            if self.lower:  # the full symmetric matrix from its lower triangle
                K = sp.csc_matrix(K + sp.tril(K, -1, format="csc").T)
            try:
                self._lu = sla.splu(K, permc_spec="MMD_AT_PLUS_A", diag_pivot_thresh=0.0,
                                    options={"SymmetricMode": True})
            except RuntimeError as e:  # "Factor is exactly singular"
                raise NotPositiveDefinite(str(e)) from e
        return self

    def _lower(self, K: sp.csc_matrix) -> sp.csc_matrix:
        """K's lower triangle with every diagonal entry (a lower K as it is, when it has them)."""
        return _with_diagonal(K if self.lower else sp.tril(K, format="csc"))

    def solve(self, r: np.ndarray) -> np.ndarray:
        if self.backend == "pardiso":
            return self._chol.solve(r)
        if self.backend == "cholmod":
            return self._chol(r)
        return self._lu.solve(r)

    @property
    def nnz(self) -> int:
        """Nonzeros of the factor(s): L for Cholesky, L + U for LU."""
        if self.backend == "pardiso":
            return self._chol.nnz
        if self.backend == "cholmod":
            return int(self._chol.L().nnz)
        return int(self._lu.L.nnz + self._lu.U.nnz)
