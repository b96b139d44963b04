"""Report figures, rendered headless (:func:`bsi_icp.viz.figure`) into PNG bytes.

- :func:`figure6`: the paper's Figure 6: per run, mean and max isometric distortion and the
  number of flipped elements (tets for cage methods, triangles for peers) against the fit,
  one colour per method. Infinite distortion (a flipped element) is drawn at the top edge
  with an upward triangle.
- :func:`distribution`: per-element isometric distortion of several runs of one pair
  (the paper's section 6.1 inset), histogram on a log axis.
- :func:`renders`: source, deformed source(s) and target, the deformed ones coloured by
  per-triangle isometric distortion max(σ1, 1/σ2) of the surface map.
- :func:`distance_renders`: each deformed source coloured by its distance to the target
  (per vertex, over the target's bounding-box diagonal; a triangle shows its vertices' mean).
- :func:`timings`: mean seconds per stage and method, stacked bars.
"""

from __future__ import annotations

from typing import Optional, Sequence

import matplotlib.cm
import matplotlib.colors
import matplotlib.ticker
import numpy as np

from ..viz import colormap, figure
from ..viz import png as _png

MARKERS = "os^Dv<>pP*X"


def png(fig) -> bytes:
    return _png(fig, dpi=110, bbox_inches="tight")


def _colors(methods: Sequence[str]) -> dict:
    cmap = colormap("tab10")
    return {m: cmap(i % 10) for i, m in enumerate(methods)}


def _column(rows, key) -> np.ndarray:
    return np.array([float(r["metrics"].get(key, np.nan)) if r["metrics"].get(key) is not None else np.nan
                     for r in rows], dtype=float)


def figure6(rows: list[dict], fit_key: str = "fit_rms") -> bytes:
    """Three panels vs ``metrics[fit_key]``: isometric_mean, isometric_max, flipped; ok runs only."""
    methods = sorted({r["method"] for r in rows})
    colors = _colors(methods)
    panels = [("isometric_mean", "mean isometric distortion", True),
              ("isometric_max", "max isometric distortion", True),
              ("flipped", "flipped elements (tets / triangles)", False)]
    fig = figure((15, 4.4))
    axes = fig.subplots(1, 3)
    for ax, (key, label, logy) in zip(axes, panels):
        tops = []
        for i, m in enumerate(methods):
            sub = [r for r in rows if r["method"] == m]
            x, y = _column(sub, fit_key), _column(sub, key)
            fin = np.isfinite(x) & np.isfinite(y)
            ax.scatter(x[fin], y[fin], s=18, alpha=0.75, color=colors[m], marker=MARKERS[i % len(MARKERS)],
                       label=f"{m} (n={int(fin.sum())})", edgecolors="none")
            inf = np.isfinite(x) & np.isinf(y)
            tops.append((x[inf], colors[m]))
        if logy:
            ax.set_yscale("log")
            ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:.3g}"))
            ax.yaxis.set_minor_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:.3g}"))
        else:
            ax.set_yscale("symlog", linthresh=1)
            ax.yaxis.set_major_formatter(matplotlib.ticker.FuncFormatter(lambda v, _: f"{v:g}"))
        ylim = ax.get_ylim()
        if not logy:  # counts: start at 0, and keep 0, 1, 10 readable when every run has none
            ylim = (-0.5, max(ylim[1], 10.0))
        for xs, c in tops:
            if len(xs):
                ax.scatter(xs, np.full(len(xs), ylim[1]), marker="^", s=30, color=c, clip_on=False)
        ax.set_ylim(ylim)
        ax.set_xlabel(fit_key.replace("_", " ") + (" (closest-point RMS / bbox diagonal)" if fit_key == "fit_rms" else ""))
        ax.set_ylabel(label)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="best")
    fig.suptitle("Distortion and flips against fit, per run (Figure 6); ▲ at the top: infinite (flipped)",
                 fontsize=10)
    return png(fig)


def distribution(series: dict[str, np.ndarray], title: str) -> bytes:
    """Overlaid histograms of per-element isometric distortion, one per label; flips counted in the legend."""
    fig = figure((7.5, 4))
    ax = fig.subplots()
    finite = [v[np.isfinite(v)] for v in series.values()]
    allv = np.concatenate([f for f in finite if len(f)] or [np.array([1.0])])
    lo, hi = max(1.0, float(allv.min())), max(float(allv.max()), 1.0 + 1e-6)
    bins = np.geomspace(lo, hi * 1.0001, 50) if hi / lo > 1.0001 else 50
    colors = _colors(list(series))
    for (label, v), f in zip(series.items(), finite):
        nflip = int(np.sum(~np.isfinite(v)))
        ax.hist(f, bins=bins, alpha=0.5, color=colors[label],
                label=f"{label}: {len(v)} elements, max {f.max() if len(f) else np.nan:.3g}, {nflip} flipped")
    if not np.isscalar(bins):
        ax.set_xscale("log")
    ax.set_xlabel("isometric distortion max(σ1, 1/σ3)")
    ax.set_ylabel("elements")
    ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(True, alpha=0.3)
    return png(fig)


def _surface(ax, V, F, colors=None, title="", max_faces: int = 12000):
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    if len(F) > max_faces:  # keep renders of big meshes to a few seconds; a stride keeps coverage
        keep = np.linspace(0, len(F) - 1, max_faces).astype(int)
        F = F[keep]
        colors = colors[keep] if colors is not None else None
    P = V[F]
    n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-30)
    shade = 0.35 + 0.65 * np.abs(n @ np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8]))
    base = np.array(colors) if colors is not None else np.tile([0.75, 0.75, 0.78, 1.0], (len(F), 1))
    base = base.copy()
    base[:, :3] *= shade[:, None]
    ax.add_collection3d(Poly3DCollection(P, facecolors=base, edgecolors="none"))
    lo, hi = V.min(axis=0), V.max(axis=0)
    c, r = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(c[0] - r, c[0] + r)
    ax.set_ylim(c[1] - r, c[1] + r)
    ax.set_zlim(c[2] - r, c[2] + r)
    try:  # the default 3D view leaves a wide empty margin around the unit box
        ax.set_box_aspect((1, 1, 1), zoom=1.4)
    except TypeError:  # matplotlib < 3.6: no zoom
        pass
    ax.set_axis_off()
    ax.set_title(title, fontsize=9)


def renders(pair: str, S, F, T, G, deformed: dict[str, np.ndarray], vmax: Optional[float] = None,
            rests: Optional[dict[str, np.ndarray]] = None) -> bytes:
    """One row: source, each deformed source (coloured by per-triangle isometric distortion), target.

    ``rests[m]`` is the rest shape method m's map is measured from (the aligned source for
    registration runs, see data.rest_shape); S where not given.
    """
    from bsi_icp.metrics import triangle_distortion

    rests = rests or {}

    n = 2 + len(deformed)
    fig = figure((3.3 * n, 3.6))
    ax = fig.add_subplot(1, n, 1, projection="3d")
    _surface(ax, S, F, title=f"source ({pair.split('->')[0]})")
    dist = {m: triangle_distortion(rests.get(m, S), D, F)["isometric"] for m, D in deformed.items()}
    fin = np.concatenate([d[np.isfinite(d)] for d in dist.values()] or [np.array([1.0])])
    vmax = vmax or max(float(np.percentile(fin, 99)) if len(fin) else 2.0, 1.01)
    norm = matplotlib.colors.Normalize(1.0, vmax)
    cmap = colormap("viridis")
    for i, (m, D) in enumerate(deformed.items()):
        d = dist[m]
        col = cmap(norm(np.where(np.isfinite(d), d, vmax)))
        col[~np.isfinite(d)] = (1.0, 0.0, 0.0, 1.0)  # flipped triangles in red
        ax = fig.add_subplot(1, n, 2 + i, projection="3d")
        _surface(ax, D, F, col, title=f"{m}: max {np.max(d):.3g}")
    ax = fig.add_subplot(1, n, n, projection="3d")
    _surface(ax, T, G, title=f"target ({pair.split('->')[-1]})")
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, label="triangle isometric distortion (red: flipped)")
    return png(fig)


def distance_renders(pair: str, F, T, G, deformed: dict[str, np.ndarray], vmax: Optional[float] = None) -> bytes:
    """One row: each deformed source coloured by the distance of its vertices to the target
    surface ``(T, G)`` (its points when ``G`` is empty) over the target's diagonal."""
    from bsi_icp.mesh.closest import SurfaceIndex

    index = SurfaceIndex(T, G if len(G) else None)
    diag = float(np.linalg.norm(np.ptp(T, axis=0))) or 1.0
    dist = {m: index.query(D).dist / diag for m, D in deformed.items()}
    vmax = vmax or max(max(float(np.percentile(d, 99)) for d in dist.values()), 1e-12)
    norm = matplotlib.colors.Normalize(0.0, vmax)
    cmap = colormap("magma_r")
    n = len(deformed)
    fig = figure((3.3 * n + 1.2, 3.6))
    for i, (m, D) in enumerate(deformed.items()):
        ax = fig.add_subplot(1, n, 1 + i, projection="3d")
        _surface(ax, D, F, cmap(norm(dist[m][F].mean(axis=1))),
                 title=f"{m}: mean {dist[m].mean():.3g}, max {dist[m].max():.3g}")
    sm = matplotlib.cm.ScalarMappable(norm=norm, cmap=cmap)
    fig.colorbar(sm, ax=fig.axes, shrink=0.6, label=f"distance to the target / diagonal ({pair.split('->')[-1]})")
    return png(fig)


def timings(rows: list[dict], stages: Sequence[str]) -> bytes:
    """Mean seconds per stage (stacked) for each method; ok runs only."""
    methods = sorted({r["method"] for r in rows})
    fig = figure((8, 0.5 * len(methods) + 1.6))
    ax = fig.subplots()
    left = np.zeros(len(methods))
    cmap = colormap("tab20")
    for j, st in enumerate(stages):
        vals = np.zeros(len(methods))
        for i, m in enumerate(methods):
            v = np.array([float(r["timings"][st]) for r in rows if r["method"] == m and st in r["timings"]])
            vals[i] = v.mean() if len(v) else 0.0
        ax.barh(methods, vals, left=left, color=cmap(j % 20), label=st)
        left += vals
    ax.set_xlabel("mean seconds per run")
    # below the axes: inside, it hides the bars of the last method
    ax.legend(fontsize=8, ncol=min(len(stages), 6), loc="upper center", bbox_to_anchor=(0.5, -0.16 - 0.3 / len(methods)))
    ax.grid(True, axis="x", alpha=0.3)
    return png(fig)
