"""``bsi-icp demo``: a generated pair with known correspondence, registered by both methods.

The pair (``mesh.shapes.limb_pair``) is a tapered capsule and a copy bent at a joint by a
large angle, the part beyond the joint stretched along its axis, in the same frame. Both
methods run with the same common parameters (:data:`DEMO_CONFIG`) and each its own schedule
(bsi: k⁽ⁿ⁾ = 1 + (n+1)Δ up to k_max; baseline: λ_r⁽ⁿ⁾ = λ_r^max/δⁿ down to λ_r^min). Every number of the comparison is
recomputed from the files each run wrote (:func:`measure_written`).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..atomic import write_json
from ..mesh.shapes import limb_pair

METHODS = ("bsi", "baseline")

# common parameters (the pair shares a frame: no alignment stage, and closest points find the
# bent part without automatic correspondences), then each method's schedule:
# k reaches k_max after 8 iterations, λ_r its floor after 23 (0.1/1.5^23 < 1e-5). At the
# default floor 5e-4 the ARAP term keeps the far part of the limb from turning (docs/registration.md)
DEMO_CONFIG = {"align": "none", "auto_correspondences": False, "cage": "solid", "cage_tets": 1000, "cage_levels": 1,
               "iterations": 30, "rounds": 1,
               "lambda_smooth": 1e-4, "hks_eigenpairs": 50,
               "k_max": 1.8, "delta": 0.1,
               "lambda_r_max": 0.1, "lambda_r_min": 1e-5, "delta_r": 1.5}

DEMO_PAIR = {"rings": 48, "sectors": 32, "angle": 80.0, "stretch": 1.25}

# the comparison's rows, in the order printed
KEYS = ("gt_mean", "fit_rms", "scaled_max", "scale", "flipped", "surface_folds", "coverage", "seconds")


def measure_written(folder: Path, source: Path, target: Path) -> dict:
    """The comparison values of one run, recomputed from the files it wrote.

    With Q the written deformed source, T the target (same connectivity), U the written
    deformed cage and s the written scale (bsi: the optimized global scale; baseline: the
    volume scale (Σ_j |t_j| det A_j)^{1/3}):

    - ``gt_mean`` = mean_i |Q_i − T_i| / diag(T);
    - ``fit_rms`` = √(mean d²) over the exact closest-point distances d of Q's vertices to T
      and of T's vertices to Q, over diag(T);
    - ``scaled_max`` = max over unflipped tets of max(σ1/s, s/σ3) (flipped tets counted apart);
    - ``flipped`` (det A_j ≤ 0), ``surface_folds``, ``coverage`` from
      :func:`bsi_icp.certificate.certify_files` with the bound the method claims (bsi: k, s;
      baseline: none);
    - ``seconds``: the run's total time, from ``metrics.json``.

    Parameters
    ----------
    folder : Path
        A registration folder (``RegistrationResult.save``).
    source, target : Path
        The source and target surface files of the run.

    Returns
    -------
    dict
        The keys of :data:`KEYS`, plus ``k`` (bsi's final bound, else None), ``certified``,
        ``self_intersections_new`` and ``certificate`` (the certificate's one line).
    """
    from .. import metrics
    from ..certificate import Bound, certify_files, tet_check
    from ..mesh.closest import SurfaceIndex
    from ..mesh.io import load_surface, load_tetmesh

    folder = Path(folder)
    m = json.loads((folder / "metrics.json").read_text())
    man = json.loads((folder / "registration.json").read_text())
    deformed = folder / man["deformed"]
    bsi = man["method"] == "bsi"
    bound = Bound("scaled_isometric", k=m["k_final"], s=m["scale"]) if bsi else Bound("none")
    cert = certify_files(folder / "cage_rest.vtu", folder / "cage_deformed.vtu", bound, source=source,
                         source_cage=folder / "cage_source.vtu", deformed_surface=deformed)
    CV, CT = load_tetmesh(folder / "cage_rest.vtu")
    U, _ = load_tetmesh(folder / "cage_deformed.vtu")
    _, dist, flipped = tet_check(CV, CT, U, Bound("scaled_isometric", k=np.inf, s=m["scale"]))
    Q = load_surface(deformed)
    T = load_surface(target)
    diag = metrics.bbox_diagonal(T.V)
    d = np.concatenate([SurfaceIndex(T.V, T.F).query(Q.V).dist, SurfaceIndex(Q.V, Q.F).query(T.V).dist])
    return {"gt_mean": metrics.ground_truth_error(Q.V, T.V)["gt_mean"],
            "fit_rms": float(np.sqrt(np.mean(d ** 2)) / diag),
            "scaled_max": float(dist[~flipped].max()) if (~flipped).any() else float("nan"),
            "scale": float(m["scale"]), "flipped": int(cert.flipped_tets), "surface_folds": int(cert.surface_folds),
            "coverage": float(cert.coverage), "seconds": float(m["timings"]["total"]),
            "k": float(m["k_final"]) if bsi else None, "certified": bool(cert.certified),
            "self_intersections_new": cert.self_intersections_new, "certificate": cert.line()}


def comparison_lines(rows: dict) -> list[str]:
    """The printed comparison table: one line per key of :data:`KEYS`, one column per method."""
    lines = [f"{'':16s}{'bsi-ICP':>12s}{'baseline':>12s}"]
    for key in KEYS:
        lines.append(f"{key:16s}" + "".join(f"{rows[m][key]:12.4g}" for m in METHODS))
    return lines


def run_demo(out: Path, seed: int = 0, solver: str | None = None, progress: bool = True, echo=print,
             shown: Path | None = None, config: dict | None = None, pair: dict | None = None) -> dict:
    """Register the demo pair with bsi-ICP and the baseline and compare them from the written files.

    Parameters
    ----------
    out : Path
        Output folder: ``pair/`` (source.ply, target.ply), ``bsi/`` and ``baseline/`` (each a
        registration folder) and ``comparison.json`` (method -> :func:`measure_written`).
    seed : int
        Seed of the pair (bumps, noise) and of both registrations.
    solver : str, optional
        Backend of bsi-ICP.
    shown : Path, optional
        The folder named in the messages and the manifests, where ``out`` is its staging folder.
    config, pair : dict, optional
        Overrides of :data:`DEMO_CONFIG` (both methods) and of :data:`DEMO_PAIR`.

    Returns
    -------
    dict
        ``{"bsi": row, "baseline": row}``, the rows of ``comparison.json``.
    """
    from ..mesh.io import save_surface
    from .api import register

    out = Path(out)
    pair_kw = dict(DEMO_PAIR, **(pair or {}))
    SV, SF, TV, TF = limb_pair(seed, **pair_kw)
    src, tgt = out / "pair" / "source.ply", out / "pair" / "target.ply"
    save_surface(src, SV, SF)
    save_surface(tgt, TV, TF)
    echo(f"demo pair: {len(SV)} vertices, {len(SF)} triangles; the target is bent by {pair_kw['angle']:g}° "
         f"at a joint, stretched {pair_kw['stretch']:g}× beyond it, noisy, in the same frame")
    rows = {}
    for method in METHODS:
        cfg = dict(DEMO_CONFIG, **(config or {}), method=method, seed=seed)
        if solver and method == "bsi":
            cfg["solver"] = solver
        res = register(src, tgt, cfg, ground_truth="same-connectivity", progress=progress)
        if shown is not None:   # registration.json names the pair where it will be, not in the staging folder
            res.source_path, res.target_path = Path(shown) / "pair" / src.name, Path(shown) / "pair" / tgt.name
        res.save(out / method)
        rows[method] = measure_written(out / method, src, tgt)
        line = rows[method]["certificate"]
        # the baseline claims no bound: its line is a measurement, not a certificate
        echo(f"{method}: {line}" if method == "bsi"
             else f"{method}: measured (no bound claimed): {line.split(': ', 1)[1]}")
    write_json(out / "comparison.json", {"seed": seed, "pair": pair_kw, "config": dict(DEMO_CONFIG, **(config or {})),
                                         **rows})
    echo("")
    for line in comparison_lines(rows):
        echo(line)
    return rows
