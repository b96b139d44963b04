"""End-to-end registration benchmark on human/test_source -> test_target (exact ground truth).

Runs, in one process and one run, `register` with its default configuration (default
backend), the same with the exact `clarabel` backend, and trimesh's `nricp_amberg` (an
optional import, skipped with a message when absent); prints time, ground-truth error, fit,
distortion and flips of each, the cost of each stage of ours, and the time ratios.

    python scripts/bench_register.py [--data ../shared/data] [--skip-exact] [--exact NAME] [--skip-peer]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_ours(src, tgt, overrides: dict):
    from bsi_icp.registration.api import register

    t0 = time.perf_counter()
    res = register(src, tgt, overrides, ground_truth="same-connectivity")
    wall = time.perf_counter() - t0
    m = res.metrics
    return {"wall": wall, "gt_mean": m["gt_mean"], "fit_rms": m["fit_rms"], "result": res,
            "max_dist": m["scaled_isometric_max"], "flips": m["flipped"], "surface_folds": m["surface_folds"], "coverage": m["coverage"],
            "stages": {k: res.timings.get(k, 0.0) for k in ("align", "cage", "hks", "matching", "solve", "total")},
            "k": m.get("k_final"), "cert": m.get("certificate", {})}


def run_amberg(src, tgt):
    try:
        import trimesh
        from trimesh.registration import nricp_amberg
    except ImportError as exc:
        return {"skipped": f"trimesh not installed ({exc})"}
    from bsi_icp import metrics
    from bsi_icp.mesh import folds

    S = trimesh.load(src, process=False)
    T = trimesh.load(tgt, process=False)
    t0 = time.perf_counter()
    D = nricp_amberg(S, T)
    wall = time.perf_counter() - t0
    D = np.asarray(D)
    tri = metrics.triangle_distortion(np.asarray(S.vertices), D, np.asarray(S.faces))
    gt = metrics.ground_truth_error(D, np.asarray(T.vertices))
    return {"wall": wall, "gt_mean": gt["gt_mean"], "fit_rms": float("nan"),
            "max_dist": float(np.max(tri["isometric"])), "flips": "-",
            "surface_folds": folds.surface_folds(np.asarray(S.vertices), D, np.asarray(S.faces))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--skip-exact", action="store_true")
    ap.add_argument("--exact", default="clarabel", help="exact backend to compare with (clarabel, active:clarabel)")
    ap.add_argument("--skip-peer", action="store_true")
    args = ap.parse_args()
    src, tgt = args.data / "human" / "test_source.obj", args.data / "human" / "test_target.obj"
    if not src.exists():
        print(f"data not found at {src}; pass --data")
        return 0
    rows = {"bsi (default backend)": run_ours(src, tgt, {})}
    if not args.skip_exact:
        # the default cage of this watertight source is fTetWild's, which is not deterministic:
        # the exact backend runs on the cage the default run used (so it skips building one)
        import tempfile

        with tempfile.TemporaryDirectory() as tmp:
            rows["bsi (default backend)"]["result"].save(tmp)
            rows[f"bsi ({args.exact}, exact)"] = run_ours(src, tgt, {"solver": args.exact,
                                                                    "cage_file": str(Path(tmp) / "cage_source.vtu")})
    if not args.skip_peer:
        rows["trimesh nricp_amberg"] = run_amberg(src, tgt)
    print(f"\n{'method':30s}{'wall s':>9s}{'gt mean':>10s}{'fit rms':>10s}{'max dist':>10s}{'flips':>7s}{'folds':>11s}")
    for name, r in rows.items():
        if "skipped" in r:
            print(f"{name:30s}  skipped: {r['skipped']}")
            continue
        print(f"{name:30s}{r['wall']:9.1f}{r['gt_mean']:10.4f}{r['fit_rms']:10.4f}{r['max_dist']:10.3f}"
              f"{str(r['flips']):>7s}{r['surface_folds']:11d}")
    ours = rows["bsi (default backend)"]
    print(f"\ncage of ours: {ours['result'].metrics.get('cage_kind')}, {ours['result'].metrics.get('cage_tets')} tets; "
          f"certificate: {ours['cert']}")
    print("stages of ours (s): " + ", ".join(f"{k} {v:.2f}" for k, v in ours["stages"].items()))
    base = ours["wall"]
    for name, r in rows.items():
        if "wall" in r and name != "bsi (default backend)":
            print(f"ratio {name} / ours: {r['wall'] / base:.2f}x")
    print("reference: Fast_RNRR (C++) 16 s and gt mean 0.0094 on this pair, per ../shared/data/SOURCES.md")
    return 0


if __name__ == "__main__":
    sys.exit(main())
