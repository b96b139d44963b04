"""What one interior-point iteration's factorization costs on the bench cages, against what the
machine's cores can do (issue 4's 64k round).

For each size: the cold round of ``scripts/bench_solvers.py`` (aaap + soft pulls, bsi k = 1.5,
rotations of the rest pose), and the reduced Newton matrix of ``ipm`` over every block

    K = P/mag + Σ_i Z_iᵀ H_i Z_i,    (H_i)_ab = tr(C_a G_i C_b G_i),

assembled by the solver's own ``NewtonAssembler`` with G_i = I (a Cholesky's cost depends on the
pattern only, which is the same at every iteration). PARDISO (the default factorization) then
analyses it once and refactors it three times, in double precision and in single precision;
the single factor's solve is refined once in double. Next to it: the dense matrix product's
rate on the same cores (numpy's BLAS), and what ``--iters`` factorizations (a cold round's
Newton iterations; 16 in the bench) cost at the measured and at that rate.

    python scripts/bench_factor.py --sizes 16000 64000

Prints numbers, not verdicts. Needs MKL (the extra ``mkl``).
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import scipy.sparse as sp

from bench_solvers import instance
from bsi_icp.sv.polar import closest_rotation
from bsi_icp.sv.solvers import pardiso
from bsi_icp.sv.solvers.ipm_blocks import lmi_groups
from bsi_icp.sv.solvers.ipm_newton import NewtonAssembler


def newton_matrix(size: int, cage=None) -> tuple[int, sp.csc_matrix]:
    """The number of blocks of the bench's cold round (on its box cage of about ``size`` tets,
    or on ``cage = (V, T)``) and the lower triangle of its reduced Newton matrix (CSC), the
    pattern the interior point factors at every iteration."""
    mesh, tmpl = instance(size, cage=cage)
    x0 = tmpl.initial_x(mesh.V)
    p = tmpl.round(closest_rotation(tmpl.base.blocks(x0)))
    if p.Aeq is not None and p.Aeq.shape[0]:
        raise SystemExit("bench_factor: the bench round has equalities; expected none")
    P = sp.csr_matrix(p.P)
    P = P / max(np.abs(P.data).max(), 1e-300)
    groups = lmi_groups(p, np.zeros(p.N), 1e-7)
    Ain = sp.csr_matrix(p.Ain) if p.Ain is not None and p.Ain.shape[0] else None
    asm = NewtonAssembler(P, groups, Ain, p.N)
    eye = [np.ascontiguousarray(np.broadcast_to(np.eye(g.p), (g.k, g.p, g.p))) for g in groups]
    K = asm.matrix([g.local_schur(G) for g, G in zip(groups, eye)],
                   np.ones(Ain.shape[0]) if Ain is not None else None, 1e-8)
    return p.m, K


def factor_times(L: sp.csc_matrix, single: bool, reps: int = 3, ordering: str = "metis") -> dict:
    """Analysis, best and worst of ``reps`` refactorizations, one solve and its relative
    residual (single: then after one refinement step in double), L's nonzeros and the
    factorization's flops as PARDISO reports them, under PARDISO's ``ordering``."""
    t = time.perf_counter()
    f = pardiso.PardisoFactor(L, single=single, report_flops=True, ordering=ordering)
    analysis = time.perf_counter() - t
    ts = []
    for _ in range(reps):
        t = time.perf_counter()
        f.refactor(L)
        ts.append(time.perf_counter() - t)
    b = np.random.default_rng(0).standard_normal(L.shape[0])
    K = L + sp.tril(L, -1).T
    t = time.perf_counter()
    x = f.solve(b)
    solve = time.perf_counter() - t
    res = [np.linalg.norm(K @ x - b) / np.linalg.norm(b)]
    if single:
        x = x + f.solve(b - K @ x)
        res.append(np.linalg.norm(K @ x - b) / np.linalg.norm(b))
    return {"analysis": analysis, "best": min(ts), "worst": max(ts), "solve": solve,
            "nnzL": f.nnz, "gflop": f.gflops, "res": res}


def gemm_rate(n: int = 3000, dtype=np.float64) -> float:
    """GFlop/s of an n×n matrix product on the BLAS numpy links (best of 3)."""
    a = np.random.default_rng(1).random((n, n)).astype(dtype)
    a @ a
    best = np.inf
    for _ in range(3):
        t = time.perf_counter()
        a @ a
        best = min(best, time.perf_counter() - t)
    return 2 * n ** 3 / best / 1e9


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--sizes", type=int, nargs="+", default=[16000, 64000])
    ap.add_argument("--iters", type=int, default=16, help="Newton iterations of a cold round")
    args = ap.parse_args()
    if pardiso.library() is None:
        raise SystemExit(f"bench_factor: {pardiso.unavailable_reason()}")
    rate, rate32 = gemm_rate(), gemm_rate(dtype=np.float32)
    print(f"dense matrix product on this machine: {rate:.1f} GFlop/s (float64), {rate32:.1f} (float32)")
    print(f"{'tets':>6} {'N':>6} {'nnz K':>9} {'nnz L':>9} {'GFlop':>6} {'prec':>6} {'analysis s':>10} "
          f"{'refactor s':>12} {'GFlop/s':>7} {'solve ms':>8} {'residual':>17} "
          f"{'x' + str(args.iters) + ' s':>7} {'at gemm s':>9}")
    for size in args.sizes:
        m, L = newton_matrix(size)
        for single in (False, True):
            r = factor_times(L, single)
            g = r["gflop"]
            peak = rate32 if single else rate
            res = " -> ".join(f"{v:.1e}" for v in r["res"])
            print(f"{m:6d} {L.shape[0]:6d} {L.nnz:9d} {r['nnzL']:9d} {g:6.1f} {'single' if single else 'double':>6} "
                  f"{r['analysis']:10.2f} {r['best']:6.3f}-{r['worst']:.3f} {g / r['best']:7.1f} "
                  f"{1e3 * r['solve']:8.1f} {res:>17} {args.iters * r['best']:7.2f} {args.iters * g / peak:9.2f}",
                  flush=True)


if __name__ == "__main__":
    main()
