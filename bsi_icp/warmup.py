"""``python -m bsi_icp.warmup``: compile and cache every numba kernel ahead of the first run.

The kernels are reached through what runs call, not by name: a few rounds of each numba
backend (``active``, ``ipm``, ``admm``) on every bound space, on a cage below and one above
the backends' threading threshold (``IPMSolver.THREADS_MIN`` LMI blocks, where the parallel
paths and the working-set restarts start), ``ipm`` with its centrality correctors forced on
(large cages take them), then a short registration of the demo pair with
bsi-ICP and the baseline and a short eqc deformation. numba writes each compiled signature to
``__pycache__`` beside its source (``cache=True``); later processes load it from there.
What is left uncompiled (a kernel no workload reached) is listed at the end.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

# sizes of the solver workloads (tets): below and above the threading threshold
SMALL_TETS = 300
LARGE_TETS = 2600      # 2 bound blocks per tet: 5 200 LMI blocks > THREADS_MIN = 4 000
BACKENDS = ("active", "ipm", "admm")
SPACES = (("bsi", 1.5), ("bi", 2.0), ("bcd", 2.0))


def _instance(tets: int, space: tuple[str, float]):
    """A registration-like step: pulls of a fifth of the vertices toward a bent copy, + aaap."""
    from .mesh.generate import cage_of_size
    from .sv import energies
    from .sv.problem import build
    from .sv.spaces import Space
    from .sv.step import Quadratic
    from .mesh.tetmesh import TetMesh

    V, T = cage_of_size(tets)
    mesh = TetMesh(V, T)
    rng = np.random.default_rng(0)
    idx = np.sort(rng.choice(mesh.n, max(4, mesh.n // 5), replace=False))
    s = (V[idx, 0] - V[:, 0].min()) / np.ptp(V[:, 0])
    tgt = V[idx] + np.c_[np.zeros_like(s), 0.3 * np.sin(np.pi * s) * np.ptp(V[:, 0]), 0.05 * s]
    fit = Quadratic.least_squares(energies.selection(mesh.n, idx), tgt.ravel(), 10.0 / len(idx))
    return mesh, build(mesh, "aaap", Space(*space), handles=None, extra=fit)


def solver_rounds(backend: str, tets: int, space=("bsi", 1.5), rounds: int = 2, **options) -> None:
    """Algorithm 2 rounds with ``backend`` (a cold round, then warm ones); ``options`` go to
    ``get_solver``."""
    from .sv.algorithm import algorithm2
    from .sv.solvers import get_solver

    mesh, tmpl = _instance(tets, space)
    algorithm2(tmpl.round, tmpl.initial_x(mesh.V), get_solver(backend, **options), max_rounds=rounds, eps=0.0,
               ftol=-np.inf)


def registration() -> None:
    """The demo pair, bsi-ICP (default backend) and baseline, a few iterations each."""
    from .mesh.shapes import demo_pair
    from .registration.api import register
    from .registration.demo import DEMO_CONFIG

    SV, SF, TV, TF = demo_pair(0)
    for method in ("bsi", "baseline"):
        register((SV, SF), (TV, TF), dict(DEMO_CONFIG, method=method, iterations=3), ground_truth="same-connectivity")


def deformation() -> None:
    """A short eqc deformation (the conformal space) of a small cube."""
    from .deform import DeformConfig, deform

    offsets = (0.1 * np.random.default_rng(0).standard_normal((8, 3))).tolist()
    cfg = DeformConfig.model_validate({"mesh": {"generator": "cube", "cells": [3, 3, 3]},
                                       "handles": [{"select": {"corners": True}, "offsets": offsets}],
                                       "energy": "eqc", "max_rounds": 2, "eqc_max_outer": 2})
    deform(cfg)


def workloads() -> list[tuple[str, object]]:
    """``(label, callable)`` in the order they run."""
    out = []
    for backend in BACKENDS:
        for space in SPACES:
            out.append((f"{backend} {space[0]} {SMALL_TETS} tets", lambda b=backend, s=space: solver_rounds(b, SMALL_TETS, s)))
        out.append((f"{backend} bsi {LARGE_TETS} tets", lambda b=backend: solver_rounds(b, LARGE_TETS)))
    # the interior point's centrality correctors, which it takes on factors of 400 nonzeros per
    # column and more (cages far larger than these): forced here on the small one
    out.append((f"ipm bsi {SMALL_TETS} tets, with centrality correctors",
                lambda: solver_rounds("ipm", SMALL_TETS, corr_fill=0.0)))
    out.append(("registration (demo pair, bsi and baseline)", registration))
    out.append(("deformation (eqc)", deformation))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bsi_icp.warmup", description=__doc__.split("\n\n")[0])
    ap.add_argument("-q", "--quiet", action="store_true")
    args = ap.parse_args(argv)
    from . import jit_cache

    say = (lambda *a: None) if args.quiet else (lambda msg: print(msg, flush=True))
    stale = jit_cache.stale()
    total = len(jit_cache.kernels(load=False))
    if not stale:
        say(f"numba kernels: all {total} cached")
        return 0
    say(f"compiling numba kernels once: {len(stale)} of {total} not cached, about "
        f"{jit_cache.COLD_MINUTES} min on 2 cores (later runs load them from __pycache__)")
    t_all = time.perf_counter()
    import warnings

    for label, fn in workloads():
        t0 = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            fn()
        say(f"  {label}: {time.perf_counter() - t0:.1f} s")
    left = jit_cache.stale(load=False)
    n = sum(jit_cache.compiled().values())
    say(f"compiled {n} kernel signatures in {time.perf_counter() - t_all:.0f} s"
        + (f"; not reached by any workload: {', '.join(left)}" if left else ""))
    return 0


if __name__ == "__main__":
    sys.exit(main())
