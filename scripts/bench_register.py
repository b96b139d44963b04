"""End-to-end registration benchmark: per-stage times of ours and trimesh's ``nricp_amberg``
measured in the same run on the same pairs.

Pairs (``--pairs``): ``human`` (human/test_source -> test_target, register defaults, exact
ground truth), ``jump_d03`` / ``jump_s005`` (configs/register/body.yaml with the landmark
files; exact ground truth), ``teeth`` (teeth/j01 -> j02, configs/register/anatomical.yaml; fit
only). Each of ours runs ``--repeats`` times in this process (the first run also loads the
compiled kernels) and the median wall time is reported with the stages of that run;
``nricp_amberg`` (defaults; the landmarks as its source_landmarks/target_positions on the jump
pairs; on the teeth the source pre-aligned by our alignment) runs once per pair. Prints time,
ground-truth error, fit, distortion and flips of each, and the ratio amberg / ours.
``--exact NAME`` adds a run of the human pair with an exact backend on the default run's cage.

    python scripts/bench_register.py [--data ../shared/data] [--pairs human jump_d03 jump_s005 teeth]
        [--repeats 3] [--exact clarabel] [--skip-peer] [--profile out/profile]

``--profile`` adds a pyinstrument profile of each pair's last run of ours (its wall time is then
the profiled one's, slightly longer).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
STAGES = ("correspondences", "hks", "align", "cage", "matching", "solve", "total")
LABELS = {"correspondences": "corresp."}   # the automatic correspondences (mesh.fmap)


def pairs(data: Path, which):
    import yaml

    h, t = data / "human", data / "teeth"
    body = yaml.safe_load((ROOT / "configs" / "register" / "body.yaml").read_text())
    teeth = yaml.safe_load((ROOT / "configs" / "register" / "anatomical.yaml").read_text())
    out = {}
    if "human" in which:
        out["human"] = (h / "test_source.obj", h / "test_target.obj", {}, None, "same-connectivity")
    for tag in ("d03", "s005"):
        if f"jump_{tag}" in which:
            lm = h / f"jump_landmarks_{tag}.txt"
            out[f"jump_{tag}"] = (h / "jump_source.obj", h / f"jump_target_{tag}.obj", dict(body, landmarks=str(lm)),
                                  lm, "same-connectivity")
    if "teeth" in which:
        out["teeth"] = (t / "j01.off", t / "j02.off", teeth, None, None)
    return out


def run_ours(src, tgt, cfg: dict, gt, repeats: int, profile: Path | None = None):
    from bsi_icp.registration.api import register

    runs = []
    for i in range(repeats):
        prof = None
        if profile is not None and i == repeats - 1:   # the last run, after the first has loaded everything
            from pyinstrument import Profiler

            prof = Profiler(interval=0.005)
            prof.start()
        t0 = time.perf_counter()
        res = register(src, tgt, cfg, ground_truth=gt)
        runs.append((time.perf_counter() - t0, res))
        if prof is not None:
            prof.stop()
            profile.write_text(prof.output_text(unicode=False, color=False))
    walls = [w for w, _ in runs]
    wall = statistics.median(walls)
    res = min(runs, key=lambda r: abs(r[0] - wall))[1]
    m = res.metrics
    return {"wall": wall, "walls": walls, "gt_mean": m.get("gt_mean", float("nan")), "fit_rms": m["fit_rms"],
            "result": res, "max_dist": m["scaled_isometric_max"], "flips": m["flipped"],
            "surface_folds": m["surface_folds"], "coverage": m["coverage"], "stages": {k: res.timings.get(k, 0.0) for k in STAGES},
            "iterations": m["iterations"], "k": m.get("k_final")}


def run_amberg(src, tgt, landmarks, gt, align_matrix=None):
    try:
        import trimesh
        from trimesh.registration import nricp_amberg
    except ImportError as exc:
        return {"skipped": f"trimesh not installed ({exc})"}
    from bsi_icp import metrics
    from bsi_icp.mesh import folds

    S = trimesh.load(src, process=False)
    T = trimesh.load(tgt, process=False)
    if align_matrix is not None:
        S.apply_transform(align_matrix)
    kw = {}
    if landmarks is not None:
        lm = np.loadtxt(landmarks, dtype=np.int64).reshape(-1, 2)
        kw = {"source_landmarks": lm[:, 0], "target_positions": np.asarray(T.vertices)[lm[:, 1]]}
    t0 = time.perf_counter()
    D = np.asarray(nricp_amberg(S, T, **kw))
    wall = time.perf_counter() - t0
    tri = metrics.triangle_distortion(np.asarray(S.vertices), D, np.asarray(S.faces))
    gt_mean = metrics.ground_truth_error(D, np.asarray(T.vertices))["gt_mean"] if gt else float("nan")
    return {"wall": wall, "gt_mean": gt_mean, "fit_rms": float("nan"), "max_dist": float(np.max(tri["isometric"])),
            "flips": "-", "surface_folds": folds.surface_folds(np.asarray(S.vertices), D, np.asarray(S.faces))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    ap.add_argument("--pairs", nargs="+", default=["human", "jump_d03", "jump_s005", "teeth"])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--exact", default=None, help="also run the human pair with this exact backend (clarabel, ...)")
    ap.add_argument("--skip-peer", action="store_true")
    ap.add_argument("--profile", type=Path, default=None,
                    help="write a pyinstrument profile (text) of each pair's last run of ours to PROFILE.PAIR.txt")
    args = ap.parse_args()
    todo = pairs(args.data, args.pairs)
    if not todo or not next(iter(todo.values()))[0].exists():
        print(f"data not found under {args.data}; pass --data")
        return 0
    from bsi_icp import jit_cache

    jit_cache.announce_compiling()
    rows = {}
    for name, (src, tgt, cfg, lm, gt) in todo.items():
        prof = None if args.profile is None else args.profile.with_name(f"{args.profile.name}.{name}.txt")
        ours = run_ours(src, tgt, cfg, gt, args.repeats, prof)
        rows[(name, "ours")] = ours
        if args.exact and name == "human":
            import tempfile

            with tempfile.TemporaryDirectory() as tmp:  # fTetWild's cage is not deterministic: reuse it
                ours["result"].save(tmp)
                rows[(name, f"ours ({args.exact})")] = run_ours(
                    src, tgt, dict(cfg, solver=args.exact, cage_file=str(Path(tmp) / "cage_source.vtu")), gt, 1)
        if not args.skip_peer:
            al = ours["result"].alignment if cfg.get("align", "similarity") != "none" and name == "teeth" else None
            rows[(name, "nricp_amberg")] = run_amberg(src, tgt, lm, gt, al)
        print(f"{name}: done", flush=True)
    print(f"\n{'pair':10s}{'method':22s}{'wall s':>8s}{'gt mean':>9s}{'fit rms':>9s}{'max dist':>9s}"
          f"{'flips':>6s}{'folds':>6s}{'iters':>6s}")
    for (pair, method), r in rows.items():
        if "skipped" in r:
            print(f"{pair:10s}{method:22s}  skipped: {r['skipped']}")
            continue
        print(f"{pair:10s}{method:22s}{r['wall']:8.2f}{r['gt_mean']:9.4f}{r['fit_rms']:9.4f}{r['max_dist']:9.3f}"
              f"{str(r['flips']):>6s}{r['surface_folds']:6d}{str(r.get('iterations', '-')):>6s}")
    print(f"\n{'pair':10s}" + "".join(f"{LABELS.get(k, k):>9s}" for k in STAGES) + f"{'amberg':>9s}{'ratio':>8s}   (s; ours: median of "
          f"{args.repeats}, its stages)")
    for (pair, method), r in rows.items():
        if method != "ours":
            continue
        peer = rows.get((pair, "nricp_amberg"), {})
        ratio = f"{peer['wall'] / r['wall']:7.1f}x" if "wall" in peer else "      -"
        amb = f"{peer['wall']:9.2f}" if "wall" in peer else "        -"
        print(f"{pair:10s}" + "".join(f"{r['stages'][k]:9.2f}" for k in STAGES) + amb + ratio
              + "   walls " + " ".join(f"{w:.2f}" for w in r["walls"]))
    n = sum(jit_cache.compiled().values())
    print(f"kernel signatures compiled in this process: {n}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
