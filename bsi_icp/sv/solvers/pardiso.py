"""Intel oneMKL PARDISO's sparse Cholesky (real symmetric positive definite), through ctypes.

PARDISO takes a symmetric matrix as its upper triangle in CSR. The lower triangle of K in CSC
(what the interior point assembles) has the same three arrays: column j of tril(K) lists the
rows i ≥ j, which are the columns of row j of triu(K). So ``PardisoFactor`` hands the CSC arrays
over as they are, zero-based (iparm[34] = 1), with no copy or transpose.

    f = PardisoFactor(L)   # L = tril(K), CSC with sorted indices and every diagonal entry:
                           # phase 11 (ordering, symbolic analysis)
    PardisoFactor(L, single=True)   # in single precision (iparm[27] = 1; scripts/bench_factor.py)
    f.refactor(L2)         # values on that pattern: phase 22 (numerical factorization)
    y = f.solve(r)         # phase 33, r (N,) or (N, k)

The library is the ``mkl`` wheel's ``libmkl_rt`` (extra ``mkl``), found under ``sys.prefix``;
``BSI_ICP_MKL_RT`` names another file. MKL is told to thread with GNU OpenMP (libgomp) before
its first call, so that it shares the runtime and its two threads with numba's kernels and
CHOLMOD rather than start a second OpenMP runtime that would spin beside them.

Why PARDISO: its numerical factorization, and so a cold interior-point round, is faster than
CHOLMOD's on OpenBLAS with the same iterations and objective (docs/benchmarks.md,
"Factorization").
"""

from __future__ import annotations

import ctypes
import glob
import os
import sys
import weakref

import numpy as np
import scipy.sparse as sp

_GNU = 3          # MKL_THREADING_GNU
_LP64 = 0         # MKL_INTERFACE_LP64: 32-bit integers
_SPD = 2          # mtype: real symmetric positive definite
_ERRORS = {-1: "input inconsistent", -2: "not enough memory", -3: "reordering problem",
           -4: "zero pivot (matrix not positive definite)", -5: "unclassified internal error",
           -6: "reordering failed", -7: "diagonal matrix is singular", -8: "32-bit integer overflow",
           -9: "not enough memory for out-of-core", -10: "error opening out-of-core files",
           -11: "read/write error with out-of-core files", -12: "wrong pardiso_64 usage"}

_LIB = None       # the loaded library, or the reason it could not be loaded (str)


def _candidates() -> list[str]:
    env = os.environ.get("BSI_ICP_MKL_RT")
    if env:
        return [env]
    found = []
    for root in dict.fromkeys((sys.prefix, sys.base_prefix)):
        found += sorted(glob.glob(os.path.join(root, "lib", "libmkl_rt.so*")), key=len)
    from ctypes.util import find_library

    lib = find_library("mkl_rt")
    return found + ([lib] if lib else [])


def library():
    """The loaded ``libmkl_rt`` (ctypes.CDLL), or None when MKL is not installed."""
    global _LIB
    if _LIB is None:
        _LIB = "libmkl_rt not found (pip install 'bsi-icp[mkl]')"
        for path in _candidates():
            try:
                lib = ctypes.CDLL(path)   # RTLD_LOCAL: CHOLMOD keeps its own BLAS
                lib.pardiso  # noqa: B018 - an MKL without PARDISO is not usable
            except (OSError, AttributeError) as e:
                _LIB = f"{path}: {e}"
                continue
            lib.MKL_Set_Threading_Layer.argtypes = [ctypes.c_int]
            lib.MKL_Set_Interface_Layer.argtypes = [ctypes.c_int]
            lib.MKL_Set_Interface_Layer(_LP64)
            lib.MKL_Set_Threading_Layer(_GNU)
            P = ctypes.POINTER
            i32 = P(ctypes.c_int32)
            lib.pardiso.argtypes = [ctypes.c_void_p, i32, i32, i32, i32, i32, ctypes.c_void_p, ctypes.c_void_p,
                                    ctypes.c_void_p, ctypes.c_void_p, i32, ctypes.c_void_p, i32,
                                    ctypes.c_void_p, ctypes.c_void_p, i32]
            lib.pardiso.restype = None
            _LIB = lib
            break
    return _LIB if not isinstance(_LIB, str) else None


def unavailable_reason() -> str | None:
    """Why :func:`library` returned None (None when it did not)."""
    library()
    return _LIB if isinstance(_LIB, str) else None


def _iparm() -> np.ndarray:
    """PARDISO's 64 integer parameters (all given, iparm[0] = 1)."""
    ip = np.zeros(64, dtype=np.int32)
    ip[0] = 1     # every value below is supplied
    ip[1] = 3     # METIS nested dissection, its OpenMP version (a faster analysis than the serial
                  # one); PardisoFactor's ``ordering`` may pick AMD (0) instead
    ip[7] = 0     # no iterative refinement (the interior point solves to its own tolerance)
    ip[9] = 13    # pivot perturbation 1e-13 (not used for mtype 2)
    ip[17] = -1   # report the factor's nonzeros in iparm[17]
    ip[34] = 1    # zero-based indices
    return ip


class PardisoError(RuntimeError):
    """PARDISO returned an error code."""

    def __init__(self, phase: int, code: int):
        self.phase, self.code = phase, code
        super().__init__(f"PARDISO phase {phase}: error {code} ({_ERRORS.get(code, 'unknown')})")


def _release(lib, pt, ip, n):
    """Phase −1: free PARDISO's internal memory of one factor (weakref finalizer; the factor's
    own handle and parameters)."""
    err = ctypes.c_int32(0)
    one, mt, ph, nn, nrhs, msg = (ctypes.c_int32(v) for v in (1, _SPD, -1, n, 1, 0))
    lib.pardiso(pt.ctypes.data, ctypes.byref(one), ctypes.byref(one), ctypes.byref(mt), ctypes.byref(ph),
                ctypes.byref(nn), None, None, None, None, ctypes.byref(nrhs), ip.ctypes.data,
                ctypes.byref(msg), None, None, ctypes.byref(err))


class PardisoFactor:
    """LLᵀ of a sparse SPD K given by its lower triangle in CSC (sorted row indices, every
    diagonal entry stored). The ordering and symbolic analysis (phase 11) are made once, by the
    constructor; ``refactor`` factors values on that pattern (phase 22), before the first
    ``solve`` (phase 33) too."""

    ORDERINGS = {"metis": 3, "amd": 0}   # iparm[1]: METIS in its OpenMP version, or AMD

    def __init__(self, L: sp.csc_matrix, single: bool = False, report_flops: bool = False,
                 ordering: str = "metis"):
        lib = library()
        if lib is None:
            raise ImportError(unavailable_reason())
        L = sp.csc_matrix(L)
        L.sort_indices()
        n = L.shape[0]
        self.lib, self.n = lib, n
        self.indptr = L.indptr.astype(np.int32)
        self.indices = L.indices.astype(np.int32)
        self.pt = np.zeros(64, dtype=np.int64)   # PARDISO's opaque handle
        if ordering not in self.ORDERINGS:
            raise ValueError(f"PardisoFactor: ordering {ordering!r}: choose one of {', '.join(self.ORDERINGS)}")
        self.iparm = _iparm()
        self.iparm[1] = self.ORDERINGS[ordering]
        self.ordering = ordering
        self.iparm[18] = -1 if report_flops else 0   # the factorization's MFlops, in the analysis
        self.iparm[27] = 1 if single else 0         # single precision: values, b and x are float32
        self.dtype = np.float32 if single else np.float64
        self._data = None
        self._finalizer = weakref.finalize(self, _release, lib, self.pt, self.iparm, n)
        self._call(11, np.ascontiguousarray(L.data, dtype=self.dtype))

    def _call(self, phase: int, data: np.ndarray, b: np.ndarray | None = None, x: np.ndarray | None = None):
        err = ctypes.c_int32(0)
        nrhs = 1 if b is None or b.ndim == 1 else b.shape[1]
        ints = [ctypes.c_int32(v) for v in (1, 1, _SPD, phase, self.n, nrhs, 0)]
        maxfct, mnum, mtype, ph, n, nr, msglvl = (ctypes.byref(v) for v in ints)
        self.lib.pardiso(self.pt.ctypes.data, maxfct, mnum, mtype, ph, n, data.ctypes.data,
                         self.indptr.ctypes.data, self.indices.ctypes.data, None, nr, self.iparm.ctypes.data,
                         msglvl, None if b is None else b.ctypes.data, None if x is None else x.ctypes.data,
                         ctypes.byref(err))
        if err.value:
            raise PardisoError(phase, err.value)

    def refactor(self, L: sp.csc_matrix) -> "PardisoFactor":
        """New values on the pattern of the analysed matrix."""
        if (L.shape[0] != self.n or len(L.indices) != len(self.indices)
                or not np.array_equal(L.indptr, self.indptr) or not np.array_equal(L.indices, self.indices)):
            raise ValueError("PardisoFactor.refactor: the pattern differs from the analysed one")
        data = np.ascontiguousarray(L.data, dtype=self.dtype)
        self._call(22, data)
        self._data = data   # phase 33 reads the matrix again
        return self

    def solve(self, r: np.ndarray) -> np.ndarray:
        """K y = r for r of shape (N,) or (N, k), in the factor's precision; y is float64."""
        if self._data is None:
            raise RuntimeError("PardisoFactor.solve: no values factored yet (call refactor)")
        r = np.asarray(r, dtype=self.dtype)
        b = np.asfortranarray(r) if r.ndim == 2 else np.ascontiguousarray(r)
        x = np.empty_like(b)
        self._call(33, self._data, b, x)
        return x.astype(np.float64, copy=False)

    @property
    def nnz(self) -> int:
        """Nonzeros of L (PARDISO's iparm[17] after the analysis)."""
        return int(self.iparm[17])

    @property
    def gflops(self) -> float | None:
        """Floating-point operations of one factorization, 10⁹ (made with ``report_flops``)."""
        return float(self.iparm[18]) / 1e3 if self.iparm[18] > 0 else None
