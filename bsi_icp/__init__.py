"""bsi-icp: non-rigid registration with bounded isometric distortion and no flipped tets.

Implements Kovalsky, Aigerman, Basri, Lipman, "Controlling Singular Values with Semidefinite
Programming", SIGGRAPH 2014.
"""

__version__ = "0.1.0"
