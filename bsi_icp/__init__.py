"""bsi-icp: non-rigid registration with bounded isometric distortion and no flipped tets.

Implements Kovalsky, Aigerman, Basri, Lipman, "Controlling Singular Values with Semidefinite
Programming", SIGGRAPH 2014.
"""

__version__ = "0.1.0"


def __getattr__(name):
    # `bsi_icp.register(...)` without importing the registration stack at package import
    if name == "register":
        from .registration.api import register

        return register
    if name == "RegistrationResult":
        from .registration.result import RegistrationResult

        return RegistrationResult
    raise AttributeError(f"module 'bsi_icp' has no attribute {name!r}")
