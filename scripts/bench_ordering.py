"""PARDISO's two fill-reducing orderings on the interior point's Newton matrix: the factor's
nonzeros, its flops, the analysis and the refactorization times, and the ordering SPDFactor
keeps (``spd.least_fill``: the one whose factor has fewer nonzeros).

The matrices: the reduced Newton matrix over every block of a cold bench round (``K = P/mag
+ Σ_i Z_iᵀ Z_i``, as in ``scripts/bench_factor.py``: a Cholesky's cost depends on the pattern
only), on the bench's box cages (``--sizes``) and on the solid cages a registration builds
around closed surfaces (``--meshes PATH:TETS``, the grid cage of ``cage_tets`` = TETS; a path
that is not there is skipped with a line).

    python scripts/bench_ordering.py --sizes 4000 16000 \\
        --meshes ../shared/data/human/jump_source.obj:8000 ../shared/data/human/test_source.obj:16000

Prints numbers, not verdicts. Needs MKL (the extra ``mkl``).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import scipy.sparse as sp

from bench_factor import factor_times, newton_matrix
from bsi_icp.mesh.io import load_surface
from bsi_icp.mesh.solid_cage import solid_cells
from bsi_icp.sv.solvers import pardiso, spd


def orderings(L: sp.csc_matrix, reps: int = 5) -> dict:
    """Per ordering, ``bench_factor.factor_times`` in double precision (nonzeros of L, GFlop,
    the analysis and the best of ``reps`` refactorizations); and the ordering
    ``spd.least_fill`` keeps."""
    out = {name: factor_times(L, False, reps, ordering=name) for name in ("metis", "amd")}
    out["kept"] = spd.least_fill(L).ordering
    return out


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="*", default=[4000, 16000], help="box cages of about this many tets")
    ap.add_argument("--meshes", nargs="*", default=[], metavar="PATH:TETS",
                    help="closed surfaces, each with the cage_tets of its solid cage")
    args = ap.parse_args()
    if pardiso.library() is None:
        raise SystemExit(f"bench_ordering: {pardiso.unavailable_reason()}")
    cases = [(f"box {size}", size, None) for size in args.sizes]
    for spec in args.meshes:
        path, _, tets = spec.rpartition(":")
        if not path or not tets.isdigit():
            raise SystemExit(f"bench_ordering: --meshes {spec!r}: expected PATH:TETS, e.g. body.obj:8000")
        if not Path(path).exists():
            print(f"{path}: not there, skipped")
            continue
        S = load_surface(path)
        cases.append((f"{Path(path).name} solid", int(tets), solid_cells(S.V, S.F, target_tets=int(tets)).tets()))
    print(f"{'cage':<26} {'tets':>6} {'N':>6} {'ordering':<8} {'nnz L':>9} {'GFlop':>6} {'analysis ms':>11} "
          f"{'refactor ms':>11}  kept")
    for name, size, cage in cases:
        m, L = newton_matrix(size, cage=cage)
        r = orderings(L)
        for o in ("metis", "amd"):
            v = r[o]
            print(f"{name:<26} {m:6d} {L.shape[0]:6d} {o:<8} {v['nnzL']:9d} {v['gflop'] or 0:6.3f} "
                  f"{1e3 * v['analysis']:11.1f} {1e3 * v['best']:11.2f}  {'*' if r['kept'] == o else ''}",
                  flush=True)


if __name__ == "__main__":
    main()
