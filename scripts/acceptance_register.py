"""Registration acceptance cases of the registration issue on ../shared/data, both methods.

For each case: register with bsi-ICP and the baseline, write the outputs, then re-read the
written cage files and recompute flips and the max scaled isometric distortion (with the
scale stored in metrics.json), so the guarantee is checked on what was written.

    python scripts/acceptance_register.py [--cases human,jump,jump-nolm,camel,teeth] [--out out/acceptance]
        [--methods bsi,baseline] [--set key=value ...]

Prints one table (markdown) and writes OUT/acceptance.json.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
DATA = ROOT.parent / "shared" / "data"


def _preset(name: str) -> dict:
    import yaml

    return yaml.safe_load((ROOT / "configs" / "register" / f"{name}.yaml").read_text())


# human test pair: the register defaults; jump pairs (large articulation, landmarks):
# configs/register/body.yaml; teeth: configs/register/anatomical.yaml
BODY: dict = {}
JUMP = _preset("body")
TEETH = _preset("anatomical")


def cases(which):
    h = DATA / "human"
    t = DATA / "teeth"
    out = []
    if "human" in which:
        out.append(("human test", h / "test_source.obj", h / "test_target.obj", BODY, None, "same-connectivity"))
    if "jump" in which:
        for tag in ("d03", "s005"):
            out.append((f"jump {tag} +landmarks", h / "jump_source.obj", h / f"jump_target_{tag}.obj",
                        JUMP, h / f"jump_landmarks_{tag}.txt", "same-connectivity"))
    if "jump-nolm" in which:
        for tag in ("d03", "s005"):
            out.append((f"jump {tag} no landmarks", h / "jump_source.obj", h / f"jump_target_{tag}.obj",
                        JUMP, None, "same-connectivity"))
    if "camel" in which:   # frames of one gallop, in one coordinate frame; the register defaults
        c = DATA / "camel"
        for a, b in (("01", "03"), ("01", "06"), ("06", "01")):
            out.append((f"camel {a}->{b}", c / f"camel-gallop-{a}.off", c / f"camel-gallop-{b}.off", BODY, None, None))
    if "teeth" in which:
        for a, b in (("a10", "a13"), ("j01", "j02"), ("x03", "x04")):
            for s, d in ((a, b), (b, a)):
                out.append((f"teeth {s}->{d}", t / f"{s}.off", t / f"{d}.off", TEETH, None, None))
    return out


def check_written(folder: Path) -> dict:
    """Flips and max scaled isometric distortion recomputed from the written cage files."""
    import meshio

    from bsi_icp import metrics
    from bsi_icp.mesh.tetmesh import TetMesh

    rest = meshio.read(folder / "cage_rest.vtu")
    dfm = meshio.read(folder / "cage_deformed.vtu")
    m = json.loads((folder / "metrics.json").read_text())
    mesh = TetMesh(rest.points, rest.cells_dict["tetra"])
    per = metrics.tet_distortion(mesh.jacobians(dfm.points), m["scale"])
    return {"written_flips": int(per["flipped"].sum()), "written_max_scaled": float(per["scaled_isometric"].max())}


def landmark_error(folder: Path, target: Path) -> dict | None:
    """How far the landmarks used (a file's or the automatic ones) are from the ground truth,
    read from the written correspondences.npz: mean and count above 5 % of T's diagonal."""
    import numpy as np

    from bsi_icp.mesh.io import load_surface

    z = np.load(folder / "correspondences.npz")
    if len(z["lm_src"]) == 0:
        return None
    T = load_surface(target, repair=False).V
    e = np.linalg.norm(z["lm_pts"] - T[z["lm_src"]], axis=1) / np.linalg.norm(np.ptp(T, axis=0))
    return {"mean": float(e.mean()), "above_5pct": int((e > 0.05).sum()), "count": int(len(e))}


def main():
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--cases", default="human,jump,teeth")
    ap.add_argument("--methods", default="bsi,baseline")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "acceptance")
    ap.add_argument("--set", nargs="*", default=[], help="config overrides key=value (YAML values)")
    args = ap.parse_args()
    import yaml

    from bsi_icp.registration.api import register

    extra = {k: yaml.safe_load(v) for k, v in (s.split("=", 1) for s in args.set)}
    rows = []
    args.out.mkdir(parents=True, exist_ok=True)
    for name, src, tgt, cfg, lm, gt in cases(args.cases.split(",")):
        if not src.exists():
            print(f"{name}: data not found ({src}), skipped")
            continue
        for method in args.methods.split(","):
            c = dict(cfg, method=method, **extra)
            if lm is not None:
                c["landmarks"] = str(lm)
            folder = args.out / f"{name.replace(' ', '_').replace('>', '')}_{method}"
            t0 = time.perf_counter()
            res = register(src, tgt, c, ground_truth=gt)
            res.save(folder)
            row = {"case": name, "method": method, "seconds": time.perf_counter() - t0,
                   **{k: res.metrics.get(k) for k in ("gt_mean", "gt_initial_mean", "fit_rms", "scaled_isometric_max",
                                                      "isometric_max", "flipped", "surface_folds", "coverage", "self_intersections_new", "certified", "k_final",
                                                      "cage_tets", "iterations")},
                   "start": (res.metrics.get("alignment_hypotheses") or {}).get("chosen", res.metrics.get("alignment_method")),
                   "auto_landmarks": (res.metrics.get("auto_correspondences") or {}).get("landmarks"),
                   "landmark_gt": landmark_error(folder, tgt) if gt == "same-connectivity" else None,
                   "timings": res.timings, **check_written(folder)}
            rows.append(row)
            print(json.dumps(row), flush=True)
            (args.out / "acceptance.json").write_text(json.dumps(rows, indent=2))
    print("\n| case | method | start | auto landmarks | gt mean (initial) | fit RMS | max scaled dist (written) "
          "| flips (written) | surface folds | coverage | s |")
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        gt = f"{r['gt_mean']:.4f} ({r['gt_initial_mean']:.4f})" if r["gt_mean"] is not None else "-"
        print(f"| {r['case']} | {r['method']} | {r['start']} | {r['auto_landmarks'] or '-'} | {gt} | {r['fit_rms']:.4f} | {r['written_max_scaled']:.4f} | "
              f"{r['written_flips']} | {r['surface_folds']} | {r['coverage']} | {r['seconds']:.0f} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
