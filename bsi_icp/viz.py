"""Headless pictures of surfaces and tet meshes colored by a per-face / per-tet value.

The one way this package drives matplotlib: :func:`figure` gives a Figure on its own Agg
canvas (no display, no pyplot state, no global backend switch), so it runs in tests, CI and on
servers; :func:`save` and :func:`png` write it. Plain arrays in, a PNG out:

    render_surface(V (n,3), F (f,3), values (f,) | None, path)
    render_tetmesh(V (n,3), T (m,4), tet_values (m,), path)    boundary faces, colored by their tet
    histogram({name: values (k,)}, path)                       distributions, e.g. conformal distortion

Shading: each face color is scaled by 0.55 + 0.45·|n·l| for a fixed light l, which is enough
to read the shape; faces are depth-sorted by matplotlib (painter's algorithm).
"""

from __future__ import annotations

import io
from pathlib import Path

import numpy as np

from .mesh.tetmesh import boundary_face_owners

_LIGHT = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])


def figure(size: tuple[float, float] = (6.4, 4.8), dpi: float | None = None):
    """A matplotlib ``Figure`` of ``size`` inches on its own Agg canvas (``dpi`` None: rcParams)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=size, dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def colormap(name: str):
    """The registered matplotlib colormap ``name`` (a copy, safe to modify)."""
    import matplotlib

    return matplotlib.colormaps[name]


def save(fig, path, **savefig) -> Path:
    """Write ``fig`` to ``path`` (its folder is created); keywords go to ``Figure.savefig``."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, **savefig)
    return path


def png(fig, **savefig) -> bytes:
    """``fig`` as PNG bytes; keywords go to ``Figure.savefig``."""
    buf = io.BytesIO()
    fig.savefig(buf, format="png", **savefig)
    return buf.getvalue()


def _shade(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-300)
    return 0.55 + 0.45 * np.abs(n @ _LIGHT)


def render_surface(V: np.ndarray, F: np.ndarray, values: np.ndarray | None, path, *, title: str = "",
                   label: str = "", cmap: str = "viridis", vmin: float | None = None,
                   vmax: float | None = None, bad: np.ndarray | None = None, bad_color=(1.0, 0.0, 1.0),
                   rest: np.ndarray | None = None, view: tuple[float, float] = (22.0, -60.0),
                   size: tuple[float, float] = (7.0, 4.8), dpi: int = 120) -> Path:
    """Write a PNG of triangles ``F (f, 3)`` on ``V (n, 3)``.

    ``values (f,)`` colors the faces through ``cmap`` on [vmin, vmax] (non-finite values and
    faces with ``bad (f,) bool`` in ``bad_color``, e.g. flipped tets), with a colorbar named
    ``label``; None gives a plain gray surface. ``rest (n, 3)`` draws the rest shape's bounding
    box in light gray for reference.
    """
    from matplotlib import cm, colors
    from mpl_toolkits.mplot3d.art3d import Line3DCollection, Poly3DCollection

    V = np.asarray(V, dtype=float)
    F = np.asarray(F, dtype=np.int64)
    fig = figure(size, dpi)
    ax = fig.add_subplot(111, projection="3d")
    shade = _shade(V, F)[:, None]
    if values is None:
        rgb = np.full((len(F), 3), 0.75)
        sm = None
    else:
        v = np.asarray(values, dtype=float)
        if v.shape != (len(F),):
            raise ValueError(f"values must have one entry per face, shape ({len(F)},), got {v.shape}")
        finite = np.isfinite(v)
        lo = float(np.min(v[finite])) if vmin is None and finite.any() else (vmin if vmin is not None else 0.0)
        hi = float(np.max(v[finite])) if vmax is None and finite.any() else (vmax if vmax is not None else 1.0)
        hi = hi if hi > lo else lo + 1e-12
        norm = colors.Normalize(lo, hi, clip=True)
        cmap_ = colormap(cmap)
        rgb = cmap_(norm(np.where(finite, v, hi)))[:, :3]
        mark = ~finite if bad is None else (~finite | np.asarray(bad, dtype=bool))
        rgb[mark] = bad_color
        sm = cm.ScalarMappable(norm=norm, cmap=cmap_)
    face = np.clip(rgb * shade, 0, 1)
    poly = Poly3DCollection(V[F], facecolors=face, edgecolors=(0, 0, 0, 0.15), linewidths=0.2)
    ax.add_collection3d(poly)
    pts = V if rest is None else np.vstack([V, rest])
    if rest is not None:
        lo_, hi_ = rest.min(0), rest.max(0)
        c = np.array([[hi_[i] if (k >> i) & 1 else lo_[i] for i in range(3)] for k in range(8)])
        edges = [(a, b) for a in range(8) for b in range(a + 1, 8) if bin(a ^ b).count("1") == 1]
        ax.add_collection3d(Line3DCollection([c[[a, b]] for a, b in edges], colors=(0.6, 0.6, 0.6, 0.6),
                                             linewidths=0.6, linestyles="dashed"))
    lo_, hi_ = pts.min(0), pts.max(0)
    mid, r = (lo_ + hi_) / 2, float(np.max(hi_ - lo_)) / 2 or 1.0
    ax.set_xlim(mid[0] - r, mid[0] + r)
    ax.set_ylim(mid[1] - r, mid[1] + r)
    ax.set_zlim(mid[2] - r, mid[2] + r)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(*view)
    ax.set_axis_off()
    if title:
        ax.set_title(title, fontsize=9)
    if sm is not None:
        cb = fig.colorbar(sm, ax=ax, shrink=0.7, pad=0.02, extend="max" if vmax is not None else "neither")
        if label:
            cb.set_label(label, fontsize=8)
    fig.subplots_adjust(left=0, right=0.95, top=0.93, bottom=0.02)
    return save(fig, path)


def render_tetmesh(V: np.ndarray, T: np.ndarray, tet_values: np.ndarray | None, path, *,
                   bad: np.ndarray | None = None, **kw) -> Path:
    """PNG of the boundary of tet mesh ``(V (n,3), T (m,4))``, each boundary face colored by the
    value of its tet ``tet_values (m,)``; ``bad (m,) bool`` marks tets (e.g. flipped). Other
    keywords as :func:`render_surface`."""
    F, owner = boundary_face_owners(T, V)
    vals = None if tet_values is None else np.asarray(tet_values, dtype=float)[owner]
    fb = None if bad is None else np.asarray(bad, dtype=bool)[owner]
    return render_surface(V, F, vals, path, bad=fb, **kw)


def histogram(series: dict, path, *, weights: dict | None = None, bins: int = 60, xlabel: str = "",
              title: str = "", log: bool = False, size: tuple[float, float] = (6.0, 3.6),
              dpi: int = 120) -> Path:
    """PNG of overlaid histograms of ``{name: values (k,)}`` (optionally weighted, e.g. by tet
    volume), on common bins (log-spaced on a log axis with ``log``, values must then be > 0);
    each series' maximum is marked by a triangle, as in the paper's Figure 2 inset.
    Non-finite values are left out and counted in the legend."""
    fig = figure(size, dpi)
    ax = fig.add_subplot(111)
    clean = {k: np.asarray(v, dtype=float) for k, v in series.items()}
    allv = np.concatenate([v[np.isfinite(v)] for v in clean.values()])
    if not allv.size:
        edges = np.linspace(0, 1, bins + 1)
    elif log:
        lo, hi = allv.min(), allv.max()
        edges = np.geomspace(lo, hi if hi > lo else lo * 1.01, bins + 1)
        ax.set_xscale("log")
    else:
        edges = np.linspace(allv.min(), allv.max(), bins + 1)
    for i, (name, v) in enumerate(clean.items()):
        ok = np.isfinite(v)
        w = None if weights is None or name not in weights else np.asarray(weights[name], dtype=float)[ok]
        color = f"C{i}"
        extra = f", {int((~ok).sum())} non-finite" if (~ok).any() else ""
        h, _, _ = ax.hist(v[ok], bins=edges, weights=w, alpha=0.55, color=color,
                          label=f"{name}: max {v[ok].max():.4g}{extra}")
        ax.plot([v[ok].max()], [0], marker="^", markersize=10, color=color, clip_on=False)
    ax.set_xlabel(xlabel)
    ax.set_ylabel("volume fraction" if weights else "tets")
    if title:
        ax.set_title(title, fontsize=10)
    ax.legend(fontsize=8)
    fig.tight_layout()
    return save(fig, path)
