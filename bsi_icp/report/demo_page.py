"""The demo's page: ``index.html`` (self-contained) and ``comparison.png`` from a demo folder.

Reads only what ``run_demo`` wrote: the pair (``pair/``), each method's registration folder
and ``comparison.json``. The pictures show the source, the target and both deformed sources,
each face coloured by the largest scaled isometric distortion max(σ1/s, s/σ3) of the cage tets
holding its three vertices, on one colour scale [1, 2k] for both methods; faces with a vertex
in a flipped tet, or folded (``mesh.folds``), are magenta. Below, the per-tet distortion histograms of both methods
with the bound k, and the comparison table.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from bsi_icp.report import html
from bsi_icp.report.sections import Image, Section, Table, Text

METHODS = ("bsi", "baseline")
LABELS = {"bsi": "bsi-ICP", "baseline": "baseline (ARAP ICP)"}
ROWS = (("gt_mean", "ground-truth error, mean (of diag T)"), ("fit_rms", "fit RMS (of diag T)"),
        ("scaled_max", "max scaled distortion max(σ1/s, s/σ3), unflipped tets"), ("scale", "global scale s"),
        ("flipped", "flipped tets"), ("surface_folds", "surface folds"), ("coverage", "coverage"),
        ("seconds", "seconds"))
SHORT = {"gt_mean": "gt error, mean", "fit_rms": "fit RMS", "scaled_max": "max scaled distortion*"}
VIEW = (12.0, -80.0)


def per_tet_distortion(folder: Path, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """Per tet of a written cage: scaled distortion max(σ1/s, s/σ3) ``(m,)`` (inf where
    flipped) and the flipped mask ``(m,)``, from ``cage_rest.vtu`` and ``cage_deformed.vtu``."""
    from bsi_icp.certificate import Bound, tet_check
    from bsi_icp.mesh.io import load_tetmesh

    CV, CT = load_tetmesh(folder / "cage_rest.vtu")
    U, _ = load_tetmesh(folder / "cage_deformed.vtu")
    _, dist, flipped = tet_check(CV, CT, U, Bound("scaled_isometric", k=np.inf, s=scale))
    return dist, flipped


def face_values(folder: Path, P: np.ndarray, F: np.ndarray, Q: np.ndarray, scale: float
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per face of the source ``(P (n, 3), F (f, 3))`` deformed to ``Q``: the largest distortion
    of the tets holding its three vertices ``(f,)``, the marked faces ``(f,)`` (a vertex in a
    flipped tet, or folded on Q and not on P) and the per-tet distortions ``(m,)``."""
    from bsi_icp.mesh import folds
    from bsi_icp.mesh.embedding import locate
    from bsi_icp.mesh.io import load_tetmesh

    dist, flipped = per_tet_distortion(folder, scale)
    CS, CT = load_tetmesh(folder / "cage_source.vtu")   # the rest cage in the source's frame
    tet, _ = locate(CS, CT, P)
    inside = tet >= 0
    t = np.maximum(tet, 0)
    vert = np.where(inside, np.where(flipped[t], 1.0, dist[t]), 1.0)   # an uncovered vertex shows no distortion
    bad = folds.new_folds(P, Q, F) | (inside & flipped[t])[F].any(axis=1)
    return vert[F].max(axis=1), bad, dist


def comparison_figure(out: Path, rows: dict) -> bytes:
    """``comparison.png`` of the demo folder ``out`` as PNG bytes (also writes the panels into
    ``out/panels/``)."""
    import matplotlib.image

    from bsi_icp.mesh.io import load_surface
    from bsi_icp.viz import figure, png, render_surface

    k = float(rows["bsi"]["k"])
    hi = 2 * k
    S = load_surface(out / "pair" / "source.ply")
    T = load_surface(out / "pair" / "target.ply")
    panels = out / "panels"
    label = "scaled distortion max(σ1/s, s/σ3)"
    paths = [render_surface(S.V, S.F, None, panels / "source.png", view=VIEW),
             render_surface(T.V, T.F, None, panels / "target.png", view=VIEW, rest=T.V)]
    titles = ["source", "target (same connectivity: exact correspondence)"]
    per_tet = {}
    for m in METHODS:
        r = rows[m]
        man = json.loads((out / m / "registration.json").read_text())
        Q = load_surface(out / m / man["deformed"]).V
        vals, bad, per_tet[m] = face_values(out / m, S.V, S.F, Q, r["scale"])
        titles.append(f"{LABELS[m]}: gt {r['gt_mean']:.4f}, fit {r['fit_rms']:.4f}\n"
                      f"max {r['scaled_max']:.3g}, {r['flipped']} flipped tets, {r['surface_folds']} folds")
        paths.append(render_surface(Q, S.F, vals, panels / f"{m}.png", label=label, vmin=1.0,
                                    vmax=hi, cmap="viridis", bad=bad, view=VIEW, rest=T.V))
    fig = figure((17.0, 8.0), dpi=110)
    grid = fig.add_gridspec(2, 4, height_ratios=(1.0, 1.1), hspace=0.18, wspace=0.03)
    for i, (p, title) in enumerate(zip(paths, titles)):
        ax = fig.add_subplot(grid[0, i])
        ax.imshow(_crop(matplotlib.image.imread(p)))
        ax.set_title(title, fontsize=11)
        ax.set_axis_off()
    ax = fig.add_subplot(grid[1, :2])
    fin = np.concatenate([d[np.isfinite(d)] for d in per_tet.values()])
    edges = np.geomspace(1.0, max(float(fin.max()), hi) * 1.02, 60)
    for i, m in enumerate(METHODS):
        d = per_tet[m]
        ok = np.isfinite(d)
        ax.hist(np.clip(d[ok], 1.0, None), bins=edges, alpha=0.55, color=f"C{i}",
                label=f"{LABELS[m]}: max {d[ok].max():.3g}, {int((~ok).sum())} flipped")
        # the maximum, as a triangle on the x axis (axes coordinates: the y axis is logarithmic)
        ax.plot([d[ok].max()], [0.0], marker="^", markersize=10, color=f"C{i}", clip_on=False,
                transform=ax.get_xaxis_transform())
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.axvline(k, color="k", ls="--", lw=1)
    ax.axvline(hi, color="0.5", ls=":", lw=1)
    top = ax.get_ylim()[1]
    ax.text(k, top * 0.8, f" k = {k:g}", fontsize=9, va="top")
    ax.text(hi, top * 0.8, f" 2k = {hi:g}", fontsize=9, va="top", color="0.4")
    ax.set_xlabel("per-tet scaled distortion max(σ1/s, s/σ3) (log)")
    ax.set_ylabel("tets (log)")
    ax.legend(fontsize=9, loc="upper right")
    ax = fig.add_subplot(grid[1, 2:])
    ax.set_axis_off()
    cells = [[SHORT.get(key, name)] + [_fmt(rows[m][key]) for m in METHODS] for key, name in ROWS]
    tab = ax.table(cellText=cells, colLabels=["", *[LABELS[m] for m in METHODS]], loc="center",
                   colWidths=(0.44, 0.26, 0.26), cellLoc="right")
    tab.auto_set_font_size(False)
    tab.set_fontsize(10)
    tab.scale(1.0, 1.5)
    fig.text(0.5, 0.0, "colour: the largest scaled distortion max(σ1/s, s/σ3) of the cage tets under each face, "
             f"one scale [1, {hi:g}] for both methods;\nmagenta: faces with a vertex in a flipped tet, or folded; dashed box: the "
             "target's bounding box; errors and fit over the target's bounding-box diagonal; "
             "*over the unflipped tets", ha="center", fontsize=10)
    return png(fig, bbox_inches="tight")


def _crop(img: np.ndarray, pad: int = 8) -> np.ndarray:
    """The image ``(h, w, c)`` cut to the box of its non-white pixels, with ``pad`` pixels around."""
    dark = (img[..., :3] < 0.97).any(axis=-1)
    ink = np.flatnonzero(dark.any(axis=1)), np.flatnonzero(dark.any(axis=0))
    if not len(ink[0]):
        return img
    r0, r1 = max(ink[0][0] - pad, 0), min(ink[0][-1] + pad + 1, img.shape[0])
    c0, c1 = max(ink[1][0] - pad, 0), min(ink[1][-1] + pad + 1, img.shape[1])
    return img[r0:r1, c0:c1]


def _fmt(v) -> str:
    if isinstance(v, bool) or v is None:
        return str(v)
    if isinstance(v, int):
        return str(v)
    return f"{v:.4g}"


def write_demo_page(out: Path) -> tuple[Path, Path]:
    """Write ``out/comparison.png`` and ``out/index.html`` for the demo folder ``out``.

    Parameters
    ----------
    out : Path
        A folder written by ``registration.demo.run_demo`` (``comparison.json``, ``pair/``,
        ``bsi/``, ``baseline/``).

    Returns
    -------
    (Path, Path)
        The page and the picture. The page embeds the picture as a data URI and holds the
        table of ``comparison.json``, so it is read without any other file.
    """
    from bsi_icp.atomic import atomic_path

    out = Path(out)
    data = json.loads((out / "comparison.json").read_text())
    rows = {m: data[m] for m in METHODS}
    pic = comparison_figure(out, rows)
    with atomic_path(out / "comparison.png") as tmp:
        tmp.write_bytes(pic)
    k = rows["bsi"]["k"]
    pair = data.get("pair", {})
    intro = (f"The source is a tapered capsule (a limb); the target is the same surface bent by "
             f"{pair.get('angle', 0):g}° at a joint, stretched {pair.get('stretch', 1):g}× beyond it and noisy, "
             f"in the same frame, with the source's connectivity, so the error to the ground truth is known "
             f"for every vertex. Both methods run with the same common parameters and each its own "
             f"schedule: bsi-ICP raises its bound k to {k:g}; the baseline (ARAP-regularized ICP) lowers "
             f"its ARAP weight λ_r to its floor.")
    how = ("Every number is recomputed from the written files (the cages, the deformed sources and "
           "metrics.json): the ground-truth error and the fit over the target's bounding-box diagonal, "
           "the scaled distortion with each run's global scale s (bsi: optimized with the map; "
           "baseline: the volume scale), flipped tets (det ≤ 0), surface folds (mesh.folds) and coverage "
           "(certificate.certify_files).")
    table = Table(["", *[LABELS[m] for m in METHODS]],
                  [[name, *[rows[m][key] for m in METHODS]] for key, name in ROWS])
    certs = Table(["method", "certificate of the written files"],
                  [[LABELS[m], rows[m]["certificate"]] for m in METHODS], wrap=(1,))
    seed = data.get("seed", 0)
    sections = [Section("Comparison", [Text(intro), Image("source, target, bsi-ICP and baseline results, coloured "
                                                          "by per-tet scaled distortion; per-tet histograms",
                                                          pic, "comparison"), table, Text(how)]),
                Section("Certificates", [certs, Text("The baseline claims no bound: its line reports what holds "
                                                     "(flipped tets, coverage, folds), it is not enforced.")]),
                Section("Command", [Text(f"bsi-icp demo -o OUT --seed {seed}: this folder holds pair/, bsi/ and "
                                         f"baseline/ (each a registration folder: bsi_icp.load, bsi-icp apply), "
                                         f"comparison.json and panels/.")])]
    page = html.write(out / "index.html", "bsi-icp demo: a limb bent at a joint", sections)
    return page, out / "comparison.png"
