"""``bsi-icp demo``: a generated pair with known correspondence, registered by both methods."""

from __future__ import annotations

from pathlib import Path

from ..atomic import write_json
from ..mesh.shapes import demo_pair

DEMO_CONFIG = {"align": "similarity", "cage": "enclosing", "cage_tets": 800, "iterations": 15, "rounds": 2,
               "k_max": 1.8, "delta": 0.1, "lambda_smooth": 1e-4, "lambda_r_max": 0.1, "lambda_r_min": 5e-4,
               "delta_r": 1.3, "hks_eigenpairs": 50}


def run_demo(out: Path, seed: int = 0, solver: str | None = None, progress: bool = True, echo=print,
             shown: Path | None = None) -> dict:
    """Register the demo pair with bsi-ICP and the baseline; write both results and a summary
    into ``out`` (``shown``: the folder named in the messages, where ``out`` is its staging)."""
    from ..mesh.io import save_surface
    from .api import register

    out = Path(out)
    SV, SF, TV, TF = demo_pair(seed)
    src, tgt = out / "pair" / "source.ply", out / "pair" / "target.ply"
    save_surface(src, SV, SF)
    save_surface(tgt, TV, TF)
    echo(f"demo pair: {len(SV)} vertices, {len(SF)} triangles; target bent, twisted, scaled 1.15, noisy")
    rows = {}
    for method in ("bsi", "baseline"):
        cfg = dict(DEMO_CONFIG, method=method, seed=seed)
        if solver and method == "bsi":
            cfg["solver"] = solver
        res = register(src, tgt, cfg, ground_truth="same-connectivity", progress=progress)
        if shown is not None:   # registration.json names the pair where it will be, not in the staging folder
            res.source_path, res.target_path = Path(shown) / "pair" / src.name, Path(shown) / "pair" / tgt.name
        res.save(out / method)
        echo(res.summary())
        rows[method] = {k: res.metrics[k] for k in ("gt_mean", "gt_max", "fit_rms", "scaled_isometric_max",
                                                    "scaled_isometric_mean", "isometric_max", "flipped",
                                                    "surface_folds", "coverage")}
        rows[method]["seconds"] = res.timings["total"]
    write_json(out / "comparison.json", rows)
    echo("")
    echo(f"{'':24s}{'bsi-ICP':>14s}{'baseline':>14s}")
    for key in ("gt_mean", "fit_rms", "scaled_isometric_max", "isometric_max", "flipped", "surface_folds", "coverage", "seconds"):
        a, b = rows["bsi"][key], rows["baseline"][key]
        echo(f"{key:24s}{a:14.5g}{b:14.5g}")
    echo(f"results in {shown or out}")
    return rows
