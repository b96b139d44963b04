"""Benchmark the fast backends (ipm, active, admm) against clarabel on generated cages (issue 4).

For each size: a registration-like objective (soft pulls of a random 20 % of the vertices
toward a smoothly bent and locally stretched target, plus aaap) over bsi(k=1.5);
(a) one cold round with clarabel and with each fast backend (--fast; default active and ipm),
(b) 5 Algorithm 2 rounds (max_rounds=5, eps=0) warm-started. Prints the objective gap to
clarabel, the certified worst violation, min det, times, peak resident memory of the process so
far (ru_maxrss; tracemalloc slows numpy-heavy code several-fold, so it is not used), the sparse
factorization used (cholmod or superlu) and the ratio clarabel/fast measured in the same run.
Prints numbers, not verdicts.

    python scripts/bench_solvers.py --sizes 1000 4000 16000 64000   (clarabel skipped above 20 000 tets)
"""

from __future__ import annotations

import argparse
import time
import resource

import numpy as np

from bsi_icp.mesh.generate import cage_of_size
from bsi_icp.sv import energies
from bsi_icp.sv.algorithm import algorithm2
from bsi_icp.sv.polar import closest_rotation
from bsi_icp.sv.problem import build
from bsi_icp.sv.solvers import get_solver, spd
from bsi_icp.sv.spaces import Space
from bsi_icp.sv.step import Quadratic
from bsi_icp.mesh.tetmesh import TetMesh


def bent_target(V: np.ndarray) -> np.ndarray:
    """Bend the bar by 90° about z and stretch its middle in z by up to 1.8×."""
    L = np.ptp(V[:, 0])
    s = (V[:, 0] - V[:, 0].min()) / L
    th = s * np.pi / 2
    Rr = L / (np.pi / 2)
    y = V[:, 1] - V[:, 1].mean()
    stretch = 1 + 0.8 * np.exp(-((s - 0.5) / 0.12) ** 2)
    return np.c_[(Rr + y) * np.sin(th), (Rr + y) * np.cos(th) - Rr, V[:, 2] * stretch]


def instance(target_tets: int, seed: int = 0, frac: float = 0.2, wfit: float = 10.0, cage=None):
    """The bench's step template on the box cage of about ``target_tets`` tets, or on
    ``cage = (V, T)``: aaap plus soft pulls of a random ``frac`` of the vertices toward a bent,
    stretched target, bsi with k = 1.5."""
    V, T = cage_of_size(target_tets) if cage is None else cage
    mesh = TetMesh(V, T)
    rng = np.random.default_rng(seed)
    idx = np.sort(rng.choice(mesh.n, max(4, int(frac * mesh.n)), replace=False))
    tgt = bent_target(V)[idx] + 0.02 * rng.standard_normal((len(idx), 3))
    fit = Quadratic.least_squares(energies.selection(mesh.n, idx), tgt.ravel(), wfit / len(idx))
    return mesh, build(mesh, "aaap", Space("bsi", 1.5), handles=None, extra=fit)


def timed(fn):
    t0 = time.perf_counter()
    out = fn()
    dt = time.perf_counter() - t0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # KiB on Linux
    return out, dt, peak


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[1000, 4000, 16000, 64000])
    ap.add_argument("--clarabel-max", type=int, default=20000,
                    help="skip clarabel above this many tets (it takes > 10 min per round at 64k)")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--fast", nargs="+", default=["active", "ipm"],
                    help="backends compared with clarabel (active: the default, ipm on a working set; ipm; admm)")
    args = ap.parse_args()
    print(f"{'tets':>6} {'case':<12} {'solver':<9} {'obj':>14} {'gap':>9} {'worst':>8} {'min det':>8} "
          f"{'time s':>8} {'peak MB':>8} {'ratio':>6}", flush=True)
    # compiled kernels (numba) are loaded or compiled on their first call: warm them up on a
    # small instance so that the timed solves measure the solver, not the JIT
    wm, wt = instance(200)
    wp = wt.round(closest_rotation(wt.base.blocks(wt.initial_x(wm.V))))
    for fast in args.fast:
        get_solver(fast).solve(wp)
    for size in args.sizes:
        mesh, tmpl = instance(size)
        x0 = tmpl.initial_x(mesh.V)
        p = tmpl.round(closest_rotation(tmpl.base.blocks(x0)))
        with_cl = mesh.m <= args.clarabel_max
        rc = None
        if with_cl:
            rc, tc, mc = timed(lambda: get_solver("clarabel").solve(p))
            wc = p.worst_violation(rc.x)
            print(f"{mesh.m:6d} {'cold':<12} {'clarabel':<9} {rc.objective:14.8g} {'':>9} {wc:8.1e} "
                  f"{p.residuals(rc.x)['min_det']:8.3f} {tc:8.2f} {mc:8.0f}", flush=True)
        for fast in args.fast:
            ra, ta, ma = timed(lambda: get_solver(fast).solve(p))
            gap = (ra.objective - rc.objective) / abs(rc.objective) if rc else float("nan")
            print(f"{mesh.m:6d} {'cold':<12} {fast:<9} {ra.objective:14.8g} {gap:9.1e} "
                  f"{ra.worst_violation:8.1e} {ra.min_det:8.3f} {ta:8.2f} {ma:8.0f} "
                  f"{(tc / ta if rc else float('nan')):6.1f}  it={ra.iterations} certified={ra.certified} "
                  f"fallback={getattr(ra.info, 'fallback', None)} active={getattr(ra.info, 'active', None)} "
                  f"factor={getattr(ra.info, 'factor', None) or spd.default_backend()}", flush=True)
        if not with_cl:
            print(f"{mesh.m:6d} clarabel skipped (> --clarabel-max {args.clarabel_max}: it does not finish "
                  "a round in 10 min at this size)", flush=True)
        seqs = {}
        for name in (["clarabel"] if with_cl else []) + list(args.fast):
            solver = get_solver(name)
            res, dt, mem = timed(lambda: algorithm2(tmpl.round, x0, solver, max_rounds=args.rounds, eps=0.0,
                                                    ftol=-np.inf))
            seqs[name] = (res, dt, mem)
        for name, (res, dt, mem) in seqs.items():
            for h in res.history:
                ref = seqs["clarabel"][0].history if "clarabel" in seqs else None
                g = ((h["objective"] - ref[h["round"]]["objective"]) / abs(ref[h["round"]]["objective"])
                     if ref and h["round"] < len(ref) else float("nan"))
                wv = h.get("worst_violation", float("nan"))
                print(f"{mesh.m:6d} {'round ' + str(h['round']):<12} {name:<9} {h['objective']:14.8g} "
                      f"{g:9.1e} {wv:8.1e} {'':>8} {h['seconds']:8.2f} {'':>8} "
                      f"{'' if name == 'clarabel' else 'certified=' + str(h.get('certified'))}", flush=True)
            ratio = (seqs["clarabel"][1] / dt) if "clarabel" in seqs and name != "clarabel" else float("nan")
            print(f"{mesh.m:6d} {str(args.rounds) + ' rounds':<12} {name:<9} {res.objective:14.8g} {'':>9} {'':>8} "
                  f"{res.problem.residuals(res.x)['min_det']:8.3f} {dt:8.2f} {mem:8.0f} {ratio:6.1f}", flush=True)


if __name__ == "__main__":
    main()
