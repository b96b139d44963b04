"""bsi-icp: non-rigid registration with bounded isometric distortion and no flipped tets.

Implements Kovalsky, Aigerman, Basri, Lipman, "Controlling Singular Values with Semidefinite
Programming", SIGGRAPH 2014.
"""

import os as _os
import sys as _sys

from .version import __version__  # noqa: F401

# numba's parallel kernels run on GNU OpenMP (libgomp), the runtime MKL PARDISO is told to use
# (sv.solvers.pardiso) and CHOLMOD links, so that all of them share one pool of threads on the
# machine's cores. numba tries TBB first by default; the mkl wheel brings a TBB that numba
# refuses with a warning. A priority set by the user is kept.
if "NUMBA_THREADING_LAYER_PRIORITY" not in _os.environ and "NUMBA_THREADING_LAYER" not in _os.environ:
    _os.environ["NUMBA_THREADING_LAYER_PRIORITY"] = "omp tbb workqueue"
    if "numba" in _sys.modules:  # numba read its configuration already: set it before its first launch
        _sys.modules["numba"].config.THREADING_LAYER_PRIORITY = ["omp", "tbb", "workqueue"]


def __getattr__(name):
    # `bsi_icp.register(...)` without importing the registration stack at package import
    if name == "register":
        from .registration.api import register

        return register
    if name == "load":
        from .registration.saved import load

        return load
    if name == "RegistrationResult":
        from .registration.result import RegistrationResult

        return RegistrationResult
    raise AttributeError(f"module 'bsi_icp' has no attribute {name!r}")
