"""Figures of rotations (paper §6.3): boxes drawn by orientation, the Figure 11 grid, and the
figures and tables of docs/rotations.md (``bsi-icp rotations figures``)."""

from __future__ import annotations

import math
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ..rotations import (angle, border_errors, default_corners, geodesic, grid_means, karcher_mean,
                         random_ball, riemannian_karcher_mean, slerp)
from ..sv.polar import closest_rotation
from ..viz import figure, save

_BOX = np.array([0.5, 0.32, 0.16])  # half extents: distinct so every orientation reads
_FACES = [  # (normal axis, sign, colour): +x red, +y green, +z blue, darker opposite faces
    (0, 1, "#d62728"), (0, -1, "#7f1414"), (1, 1, "#2ca02c"), (1, -1, "#145214"),
    (2, 1, "#1f77b4"), (2, -1, "#0f3b5a")]
#: Fixed orthographic camera, world z towards the viewer.
_VIEW = np.eye(3)  # looking down −z: rotations about world z are in-plane on the page


def box_polygons(R: np.ndarray) -> list:
    """Visible faces of the box rotated by ``R`` as (2D polygon (4, 2), colour, shade), back to front.

    Orthographic projection along the camera z axis; a convex box needs only back-face culling.
    """
    out = []
    for ax_, sign, colour in _FACES:
        n = np.zeros(3)
        n[ax_] = sign
        nv = _VIEW @ R @ n
        if nv[2] <= 1e-9:
            continue
        o1, o2 = [a for a in range(3) if a != ax_]
        corners = []
        for s1, s2 in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
            p = np.zeros(3)
            p[ax_] = sign * _BOX[ax_]
            p[o1], p[o2] = s1 * _BOX[o1], s2 * _BOX[o2]
            corners.append((_VIEW @ R @ p)[:2])
        out.append((np.array(corners), colour, 0.45 + 0.55 * nv[2]))
    return out


def draw_rotation(ax, R: np.ndarray, center=(0.0, 0.0), scale: float = 1.0) -> None:
    """Render ``R`` as a shaded coloured box on the 2D axes ``ax`` at ``center``."""
    from matplotlib.colors import to_rgb
    from matplotlib.patches import Polygon

    for poly, colour, shade in box_polygons(R):
        rgb = np.clip(np.array(to_rgb(colour)) * shade + 0.08, 0, 1)
        ax.add_patch(Polygon(poly * scale + np.asarray(center), closed=True, facecolor=rgb,
                             edgecolor="k", linewidth=0.4))


def _panel(ax, grid_R: np.ndarray, title: str, highlight_corners: bool = True) -> None:
    from matplotlib.patches import Rectangle

    size = grid_R.shape[0]
    for r in range(size):
        for c in range(size):
            draw_rotation(ax, grid_R[r, c], (c, size - 1 - r), 0.62)
    if highlight_corners:
        for r in (0, size - 1):
            for c in (0, size - 1):
                ax.add_patch(Rectangle((c - 0.5, size - 1 - r - 0.5), 1, 1, fill=False, linewidth=1.6))
    ax.set_xlim(-0.55, size - 0.45)
    ax.set_ylim(-0.55, size - 0.45)
    ax.set_aspect("equal")
    ax.set_xticks([])
    ax.set_yticks([])
    ax.set_title(title, fontsize=10)


def draw_grid(out: Path, ours: np.ndarray, alexa: np.ndarray, err: dict | None = None, n: int = 0) -> None:
    """Figure 11: ``ours`` and ``alexa`` grids ``(s, s, 3, 3)`` side by side, written to ``out``."""
    fig = figure((11, 5.6))
    axes = fig.subplots(1, 2)
    e = err or {}
    mo = max((v[2] for v in e.values()), default=float("nan"))
    ma = max((v[3] for v in e.values()), default=float("nan"))
    _panel(axes[0], ours, f"(a) ours: approximate Karcher mean (n = {n})\n"
           f"borders: max distance to the geodesic {mo:.2g} rad")
    _panel(axes[1], alexa, f"(b) Alexa 2002: exp(Σ w log R)\nborders: max distance to the geodesic {ma:.2g} rad")
    fig.tight_layout()
    save(fig, out, dpi=110, bbox_inches="tight")


def write_docs_figures(out: Path, seed: int = 0, solver: str = "clarabel", echo=print) -> None:
    """Write rotations_karcher.png, rotations_convergence.png and rotations_grid.png into ``out``
    and ``echo`` the Markdown tables of docs/rotations.md (random sets drawn from ``seed``)."""
    out = Path(out)
    rng = np.random.default_rng(seed)

    echo("### Geodesics vs SLERP (max over the t_i, 5 random pairs per angle)\n")
    echo("| angle | n | max error to SLERP (rad) | speed spread (rad) | so3_error | rounds | seconds |")
    echo("|---|---|---|---|---|---|---|")
    for deg in (30, 90, 150, 170, 179.5):
        for n in (8, 16):
            e, sp_, so3, rounds, secs = 0.0, 0.0, 0.0, 0, 0.0
            for _ in range(5):
                Ga = Rotation.random(random_state=rng).as_matrix()
                ax = rng.normal(size=3)
                Gb = Ga @ Rotation.from_rotvec(math.radians(deg) * ax / np.linalg.norm(ax)).as_matrix()
                t0 = time.perf_counter()
                g = geodesic(Ga, Gb, n, solver=solver)
                secs = max(secs, time.perf_counter() - t0)
                e = max(e, float(np.max(angle(g.rotations, slerp(Ga, Gb, g.t)))))
                st = angle(g.rotations[1:], g.rotations[:-1])
                sp_ = max(sp_, float(st.max() - st.min()))
                so3, rounds = max(so3, g.so3_error), max(rounds, g.rounds)
            echo(f"| {deg}° | {n} | {e:.1e} | {sp_:.1e} | {so3:.1e} | {rounds} | {secs:.3f} |")

    ns = (1, 2, 3, 4, 6, 8, 12, 16)
    echo("\n### Karcher mean vs the Riemannian mean (8 random sets, k in 3..20, ball of diameter 0.95π)\n")
    dists = []
    for _ in range(8):
        k = int(rng.integers(3, 21))
        R = random_ball(rng, k, 0.95 * np.pi / 2)
        w = rng.uniform(0.05, 1, size=k)
        M = riemannian_karcher_mean(R, w)
        res = [karcher_mean(R, w, n, solver=solver) for n in ns]
        dists.append([float(angle(r.mean, M)) for r in res])
    D = np.array(dists)
    echo("| n | " + " | ".join(map(str, ns)) + " |")
    echo("|---|" + "---|" * len(ns))
    echo("| median dist (rad) | " + " | ".join(f"{v:.1e}" for v in np.median(D, 0)) + " |")
    echo("| max dist (rad) | " + " | ".join(f"{v:.1e}" for v in D.max(0)) + " |")
    echo("| n² · median dist | " + " | ".join(f"{v:.3f}" for v in np.median(D, 0) * np.array(ns) ** 2) + " |")

    # Figure 10: three rotations, equal weights, 5 links
    R3 = np.stack([Rotation.from_euler("xyz", a, degrees=True).as_matrix()
                   for a in ((80, 10, 0), (-20, 70, 30), (10, -30, -90))])
    rows = []
    for n in ns:
        r = karcher_mean(R3, None, n, solver=solver)
        rows.append((n, r.energy, r.so3_error, r.rounds))
    M3 = riemannian_karcher_mean(R3, np.ones(3) / 3)
    lim3 = float(2 * np.mean(angle(M3[None], R3) ** 2))
    echo("\n### Energy (22a) vs n for the three rotations of Figure 10 (equal weights)\n")
    echo(f"limit 2·Σ w dist(M, R^j)² of the Riemannian mean M: {lim3:.6f}\n")
    echo("| n | energy | limit − energy | so3_error | rounds (n=1, geodesics, joint) |")
    echo("|---|---|---|---|---|")
    for n, en, so3, rd in rows:
        echo(f"| {n} | {en:.6f} | {lim3 - en:.2e} | {so3:.1e} | {rd} |")

    r5 = karcher_mean(R3, None, 5, solver=solver)
    fig = figure((7.5, 4.2))
    ax = fig.subplots()
    for j in range(3):
        for i in range(6):
            draw_rotation(ax, closest_rotation(r5.curves[j, i]), (1.2 * i, -1.2 * j), 0.8)
    ax.set_xlim(-0.8, 6.8)
    ax.set_ylim(-3.2, 0.8)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title("Approximate Karcher mean (right column) of the three rotations (left), n = 5;\n"
                 "each row is the discrete geodesic R^j → R*", fontsize=9)
    save(fig, out / "rotations_karcher.png", dpi=110, bbox_inches="tight")

    fig = figure((10, 3.8))
    axes = fig.subplots(1, 2)
    axes[0].plot(ns, [r[1] for r in rows], "o-", label="discrete energy (22a)")
    axes[0].axhline(lim3, color="k", ls="--", lw=0.8, label="2 Σ w dist² at the Riemannian mean")
    axes[0].set_xlabel("segments n")
    axes[0].set_title("Figure 10 set: energy vs n", fontsize=10)
    axes[0].legend(fontsize=8)
    axes[1].loglog(ns, np.median(D, 0), "o-", label="median over 8 sets")
    axes[1].loglog(ns, D.max(0), "s--", label="max")
    axes[1].loglog(ns, np.median(D, 0)[0] / np.array(ns) ** 2, "k:", lw=0.8, label="∝ 1/n²")
    axes[1].set_xlabel("segments n")
    axes[1].set_ylabel("dist to Riemannian mean (rad)")
    axes[1].set_title("Karcher mean error vs n", fontsize=10)
    axes[1].legend(fontsize=8)
    fig.tight_layout()
    save(fig, out / "rotations_convergence.png", dpi=110)

    C = default_corners()
    ours, alexa = grid_means(C, 5, 6, solver)
    err = border_errors(C, ours, alexa)
    draw_grid(out / "rotations_grid.png", ours, alexa, err, 6)
    echo("\n### Figure 11 borders (5×5 grid, n = 6): max angle to the border geodesic (rad)\n")
    echo("| border | ours, at the SLERP time | Alexa, at the SLERP time | ours, off the curve | Alexa, off the curve |")
    echo("|---|---|---|---|---|")
    for name, (o, a, oo, ao) in err.items():
        echo(f"| {name} | {o:.1e} | {a:.1e} | {oo:.1e} | {ao:.1e} |")
