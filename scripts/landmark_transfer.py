"""Landmark transfer on the jump pairs: source landmarks mapped through a saved registration.

For each pair (jump_source → jump_target_<pair>, configs/register/body.yaml with the pair's
landmark file), register unless RUNS/jump_<pair> already holds a registration, then map the
landmark file's source vertices s through the map (``RegistrationResult.transform``) and
measure, over the target's bounding-box diagonal:

* the mean distance to the target's corresponding vertex (vertex s: the pairs share their
  connectivity, so this is the exact ground truth), against the run's gt error (the same
  measure over every source vertex);
* the mean distance to the target vertex the landmark file names (found by SHOT features,
  some wrong).

Source vertices outside the (interior) cage are mapped by ``mls`` (what ``register`` does for
them: the deformed source) and, in a second row, by ``extrapolate`` (the nearest tet's affine map).

    python scripts/landmark_transfer.py [--pairs d03,s005] [--runs out/landmarks] [--data ../shared/data]

Prints a markdown table.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))


def run_folder(pair: str, runs: Path, data: Path) -> Path:
    import yaml

    from bsi_icp.registration.api import register

    out = runs / f"jump_{pair}"
    if (out / "registration.json").is_file():
        return out
    cfg = yaml.safe_load((ROOT / "configs" / "register" / "body.yaml").read_text())
    cfg["landmarks"] = str(data / "human" / f"jump_landmarks_{pair}.txt")
    res = register(data / "human" / "jump_source.obj", data / "human" / f"jump_target_{pair}.obj", cfg,
                   ground_truth="same-connectivity")
    res.save(out)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", default="d03,s005")
    ap.add_argument("--runs", type=Path, default=ROOT / "out" / "landmarks")
    ap.add_argument("--data", type=Path, default=ROOT.parent / "shared" / "data")
    a = ap.parse_args()

    import bsi_icp
    from bsi_icp.mesh.io import load_surface

    S = load_surface(a.data / "human" / "jump_source.obj", repair=False)
    print("| pair | landmarks | in cage | outside policy | to the corresponding vertex (mean) | "
          "to the file's target vertex (mean) | run's gt error (all vertices) |")
    print("|---|---|---|---|---|---|---|")
    for pair in a.pairs.split(","):
        out = run_folder(pair, a.runs, a.data)
        res = bsi_icp.load(out)
        T = load_surface(a.data / "human" / f"jump_target_{pair}.obj", repair=False).V
        diag = float(np.linalg.norm(np.ptp(T, axis=0)))
        lm = np.loadtxt(a.data / "human" / f"jump_landmarks_{pair}.txt", dtype=np.int64, ndmin=2)
        s, t = lm[:, 0], lm[:, 1]
        for policy in ("mls", "extrapolate"):
            got = res.cage_map.forward(S.V[s], outside=policy)
            gt = np.linalg.norm(got.points - T[s], axis=1).mean() / diag
            named = np.linalg.norm(got.points - T[t], axis=1).mean() / diag
            inside = 1.0 - got.outside.mean()
            print(f"| jump → {pair} | {len(s)} | {100 * inside:.0f} % | {policy} | {gt:.4f} | {named:.4f} | "
                  f"{res.metrics['gt_mean']:.4f} |")


if __name__ == "__main__":
    main()
