"""Time one StepProblem solve per backend on generated cages of about 1k, 4k and 16k tets.

The problem: arap over bsi(k) with the global scale s free, hard handles (one end of a 4:1:1
box cage fixed, the other twisted by 60° about the long axis and pulled 10% longer), and
rotations R_j from the polar decomposition of the same map applied as a blend (so R ≠ I,
as in round 1 of Algorithm 2). Prints one row per (tets, backend): build s, solve s,
objective, worst violation measured from x, and the ratio of total time and the relative
objective difference to clarabel.

A backend whose predicted time for a size (scaled from its previous size as tets^1.3)
exceeds ``--time-limit`` is skipped and said so.

    python scripts/bench_step.py                        # 1k, 4k, 16k; clarabel and cvxpy
    python scripts/bench_step.py --sizes 1000 --backends clarabel,cvxpy:SCS
"""

from __future__ import annotations

import argparse
import time
import warnings

import numpy as np

from bsi_icp.mesh.generate import cage_of_size
from bsi_icp.sv import problem as pb
from bsi_icp.sv.polar import closest_rotation
from bsi_icp.sv.solvers import get_solver
from bsi_icp.sv.spaces import Space
from bsi_icp.mesh.tetmesh import TetMesh


def twisted(V: np.ndarray, angle: float, stretch: float) -> np.ndarray:
    """Rotate about the long (x) axis by angle·x/L around the cage's axis and stretch x."""
    lo, hi = V.min(0), V.max(0)
    L = hi[0] - lo[0]
    c0 = 0.5 * (lo + hi)
    a = angle * (V[:, 0] - lo[0]) / L
    y, z = V[:, 1] - c0[1], V[:, 2] - c0[2]
    return np.c_[lo[0] + (V[:, 0] - lo[0]) * (1 + stretch),
                 c0[1] + np.cos(a) * y - np.sin(a) * z, c0[2] + np.sin(a) * y + np.cos(a) * z]


def make_problem(target_tets: int, k: float = 1.3):
    V, T = cage_of_size(target_tets)
    mesh = TetMesh(V, T)
    x = V[:, 0]
    fixed = np.flatnonzero(x <= x.min() + 1e-9)
    moved = np.flatnonzero(x >= x.max() - 1e-9)
    U = twisted(V, np.deg2rad(60), 0.10)
    h = pb.Handles(np.r_[fixed, moved], np.r_[V[fixed], U[moved]], hard=True)
    R = closest_rotation(mesh.jacobians(U))
    return mesh, pb.build(mesh, "arap", Space("bsi", k), h).round(R)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", default="1000,4000,16000", help="target tet counts, comma separated")
    ap.add_argument("--backends", default="clarabel,cvxpy", help="backend names (get_solver), comma separated")
    ap.add_argument("--time-limit", type=float, default=180.0, help="skip a case predicted to take longer (s)")
    args = ap.parse_args(argv)
    sizes = [int(s) for s in args.sizes.split(",") if s]
    backends = [b for b in args.backends.split(",") if b]

    print(f"{'tets':>7} {'backend':<12} {'build s':>9} {'solve s':>9} {'objective':>16} {'worst viol':>11}"
          f" {'time/clarabel':>14} {'obj rel diff':>13}")
    last: dict = {}  # backend -> (tets, total seconds)
    for size in sizes:
        t0 = time.perf_counter()
        mesh, prob = make_problem(size)
        setup_s = time.perf_counter() - t0
        ref = None
        for name in backends:
            if name in last:
                m0, s0 = last[name]
                predicted = s0 * (mesh.m / m0) ** 1.3
                if predicted > args.time_limit:
                    print(f"{mesh.m:>7} {name:<12} skipped: predicted {predicted:.0f} s > --time-limit "
                          f"{args.time_limit:g} s")
                    continue
            solver = get_solver(name)
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    res = solver.solve(prob)
            except Exception as exc:  # report and go on: a benchmark prints, it does not judge
                print(f"{mesh.m:>7} {name:<12} failed: {exc}")
                continue
            total = res.build_s + res.solve_s
            last[name] = (mesh.m, total)
            worst = prob.worst_violation(res.x)
            if name == "clarabel":
                ref = res
            ratio = f"{total / (ref.build_s + ref.solve_s):.2f}" if ref is not None else "-"
            diff = (f"{abs(res.objective - ref.objective) / max(1.0, abs(ref.objective)):.1e}"
                    if ref is not None else "-")
            note = f"  [{res.status}]" if res.status != "solved" or caught else ""
            print(f"{mesh.m:>7} {res.backend:<12} {res.build_s:>9.3f} {res.solve_s:>9.3f} "
                  f"{res.objective:>16.10g} {worst:>11.1e} {ratio:>14} {diff:>13}{note}", flush=True)
            if name == "clarabel":
                print(f"{'':>7} {'':<12} clarabel build/solve = {res.build_s / res.solve_s:.1%}"
                      f" (problem setup {setup_s:.2f} s, {prob.N} unknowns, {res.iterations} iterations)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
