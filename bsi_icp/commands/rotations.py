"""``bsi-icp rotations mean FILE``, ``grid -o out.png`` (Fig. 11) and ``figures`` (docs/rotations.md), paper §6.3.

Rotation files (full description in docs/rotations.md):

CSV, one rotation a line, ``#`` comments and blank lines ignored, an optional header naming the
columns (any order) and an optional ``weight`` column:
  quaternion   ``qw,qx,qy,qz`` (scalar first; normalized on read)
  matrix       ``m00,m01,m02,m10,…,m22`` (row-major; in SO(3) within 1e-4, then projected)
  axis-angle   ``ax,ay,az,angle`` (radians) or ``ax,ay,az,angle_deg`` (degrees)
Without a header, 4 columns are a quaternion (``--format axis-angle`` reads them as axis-angle),
9 a matrix, and one more column is the weight.

JSON: ``{"rotations": [ENTRY, …], "weights": [w, …]}`` or a bare list of entries, where ENTRY is
``{"quaternion": [w,x,y,z]}``, ``{"matrix": [[…],[…],[…]]}``, ``{"axis": [x,y,z], "angle": a}``
or ``{"axis": […], "angle_deg": a}``, each with an optional ``"weight"``; all entries use one
representation. The mean is printed in the representation (and file type) of the input.
"""

from __future__ import annotations

import csv
import io
import json
import math
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np
import typer
from scipy.spatial.transform import Rotation

from ..atomic import output_dir, output_file
from ..errors import InputError
from ..sv.polar import closest_rotation

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="SO(3) geodesics and weighted Karcher means by Algorithm 2 (paper 6.3).")

FORMATS = ("quaternion", "matrix", "axis-angle", "axis-angle-deg")
COLUMNS = {
    "quaternion": ("qw", "qx", "qy", "qz"),
    "matrix": tuple(f"m{i}{j}" for i in range(3) for j in range(3)),
    "axis-angle": ("ax", "ay", "az", "angle"),
    "axis-angle-deg": ("ax", "ay", "az", "angle_deg"),
}
#: Matrices read from files carry rounding; accept ‖RᵀR − I‖_F up to this, then project.
FILE_SO3_TOL = 1e-4


@dataclass
class RotationFile:
    """What :func:`read_rotations` returns: ``R (k, 3, 3)``, ``weights (k,)`` or None, the
    representation ``fmt``, ``kind`` ("csv" or "json") and the source line of each rotation."""

    R: np.ndarray
    weights: Optional[np.ndarray]
    fmt: str
    kind: str
    lines: list


# ------------------------------------------------------------------ one value -> matrix
def to_matrix(values, fmt: str, where: str) -> np.ndarray:
    """The rotation of ``values`` in representation ``fmt``; InputError naming ``where``."""
    v = np.asarray(values, dtype=float).ravel()
    if not np.all(np.isfinite(v)):
        raise InputError(f"{where}: non-finite value in {list(values)}")
    if fmt == "quaternion":
        norm = np.linalg.norm(v)
        if norm < 1e-12:
            raise InputError(f"{where}: the quaternion is zero; give a non-zero (qw, qx, qy, qz)")
        return Rotation.from_quat(np.r_[v[1:], v[0]] / norm).as_matrix()
    if fmt == "matrix":
        M = v.reshape(3, 3)
        err = float(np.linalg.norm(M.T @ M - np.eye(3)))
        det = float(np.linalg.det(M))
        if err > FILE_SO3_TOL or det <= 0:
            raise InputError(f"{where}: the matrix is not a rotation (‖RᵀR − I‖_F = {err:.3g}, det = {det:.3g}, "
                             f"tolerance {FILE_SO3_TOL:g}); give orthonormal rows with det +1")
        return closest_rotation(M)
    axis, ang = v[:3], v[3]
    if fmt == "axis-angle-deg":
        ang = math.radians(ang)
    norm = np.linalg.norm(axis)
    if norm < 1e-12:
        if abs(ang) < 1e-15:
            return np.eye(3)
        raise InputError(f"{where}: the axis is zero for a non-zero angle; give a non-zero axis")
    return Rotation.from_rotvec(axis / norm * ang).as_matrix()


def from_matrix(R: np.ndarray, fmt: str) -> list:
    """``R (3, 3)`` in representation ``fmt`` as a list of floats (canonical: qw ≥ 0, angle in
    [0, π] with a unit axis, the x axis for the identity)."""
    if fmt == "matrix":
        return [float(a) for a in np.asarray(R).ravel()]
    if fmt == "quaternion":
        x, y, z, w = Rotation.from_matrix(R).as_quat()
        q = np.array([w, x, y, z])
        return [float(a) for a in (q if q[0] >= 0 else -q)]
    rv = Rotation.from_matrix(R).as_rotvec()
    ang = float(np.linalg.norm(rv))
    axis = rv / ang if ang > 1e-15 else np.array([1.0, 0.0, 0.0])
    return [float(a) for a in axis] + [math.degrees(ang) if fmt == "axis-angle-deg" else ang]


# ------------------------------------------------------------------ CSV
def _is_number(tok: str) -> bool:
    try:
        float(tok)
        return True
    except ValueError:
        return False


def _header_format(names: list[str], where: str) -> tuple[str, list[int], Optional[int]]:
    """(fmt, column index of each value, column of the weight or None) from a CSV header."""
    alias = {"w": "qw", "x": "qx", "y": "qy", "z": "qz"}
    names = [alias.get(n, n) for n in (s.strip().lower() for s in names)]
    if len(set(names)) != len(names):
        raise InputError(f"{where}: repeated column in header {names}")
    wcol = names.index("weight") if "weight" in names else None
    rest = set(names) - {"weight"}
    for fmt, cols in COLUMNS.items():
        if rest == set(cols):
            return fmt, [names.index(c) for c in cols], wcol
    raise InputError(f"{where}: unrecognized header {names}; use one of "
                     + "; ".join(",".join(c) for c in COLUMNS.values()) + " (plus an optional weight)")


def _read_csv(path: Path, text: str, fmt_hint: Optional[str]) -> RotationFile:
    rows = []
    for lineno, line in enumerate(text.splitlines(), start=1):
        s = line.strip()
        if not s or s.startswith("#"):
            continue
        rows.append((lineno, next(csv.reader(io.StringIO(s), skipinitialspace=True))))
    if not rows:
        raise InputError(f"{path}: no rotations in the file")
    lineno, first = rows[0]
    if not all(_is_number(t) for t in first):
        fmt, cols, wcol = _header_format(first, f"{path}:{lineno}")
        if fmt_hint and fmt_hint != fmt and not (fmt_hint == "axis-angle" and fmt == "axis-angle-deg"):
            raise InputError(f"{path}:{lineno}: the header says {fmt} but --format says {fmt_hint}")
        width = len(first)
        rows = rows[1:]
        if not rows:
            raise InputError(f"{path}: a header but no rotations")
    else:
        width = len(first)
        base = {4: "quaternion", 5: "quaternion", 9: "matrix", 10: "matrix"}.get(width)
        if fmt_hint in ("axis-angle", "axis-angle-deg"):
            base = fmt_hint if width in (4, 5) else None
        elif fmt_hint is not None and base != fmt_hint:
            base = None
        if base is None:
            raise InputError(f"{path}:{lineno}: {width} columns without a header; expected 4 (quaternion "
                             "qw,qx,qy,qz or --format axis-angle), 9 (matrix, row-major), plus an optional "
                             "weight column, or a header line")
        fmt = base
        nval = len(COLUMNS[fmt])
        cols, wcol = list(range(nval)), (nval if width == nval + 1 else None)
    R, w, lines = [], [], []
    for lineno, toks in rows:
        where = f"{path}:{lineno}"
        if len(toks) != width:
            raise InputError(f"{where}: {len(toks)} fields, expected {width}")
        try:
            vals = [float(t) for t in toks]
        except ValueError:
            bad = next(t for t in toks if not _is_number(t))
            raise InputError(f"{where}: {bad!r} is not a number") from None
        R.append(to_matrix([vals[c] for c in cols], fmt, where))
        if wcol is not None:
            w.append(_weight(vals[wcol], where))
        lines.append(lineno)
    return _finish(path, np.array(R), np.array(w) if wcol is not None else None, fmt, "csv", lines)


def _weight(value, where: str) -> float:
    try:
        x = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{where}: weight {value!r} is not a number") from None
    if not math.isfinite(x) or x < 0:
        raise InputError(f"{where}: weight {value!r} must be finite and non-negative")
    return x


def _finish(path, R, w, fmt, kind, lines) -> RotationFile:
    if w is not None and not np.any(w > 0):
        raise InputError(f"{path}: all weights are zero; give at least one positive weight")
    return RotationFile(R, w, fmt, kind, lines)


# ------------------------------------------------------------------ JSON
def _element_lines(text: str, doc) -> list[int]:
    """Line number of each element of the rotations array (for messages)."""
    if isinstance(doc, list):
        start = text.index("[")
    else:
        m = re.search(r'"rotations"\s*:\s*\[', text)
        if m is None:
            return []
        start = m.end() - 1
    dec = json.JSONDecoder()
    pos, out = start + 1, []
    ws = re.compile(r"[\s,]*")
    while True:
        pos = ws.match(text, pos).end()
        if pos >= len(text) or text[pos] == "]":
            return out
        out.append(text.count("\n", 0, pos) + 1)
        _, pos = dec.raw_decode(text, pos)


def _entry_format(e, where: str) -> tuple[str, list]:
    if isinstance(e, list):
        flat = np.asarray(e, dtype=object).ravel().tolist() if e and isinstance(e[0], list) else e
        if len(flat) == 4:
            return "quaternion", flat
        if len(flat) == 9:
            return "matrix", flat
        raise InputError(f"{where}: a bare list must have 4 (quaternion) or 3×3 / 9 (matrix) numbers")
    if not isinstance(e, dict):
        raise InputError(f"{where}: expected an object like {{\"quaternion\": [w, x, y, z]}}")
    keys = set(e) - {"weight"}
    if keys == {"quaternion"}:
        return "quaternion", e["quaternion"]
    if keys == {"matrix"}:
        m = e["matrix"]
        return "matrix", (np.asarray(m, dtype=object).ravel().tolist() if isinstance(m, list) else m)
    if keys == {"axis", "angle"}:
        return "axis-angle", list(e["axis"]) + [e["angle"]]
    if keys == {"axis", "angle_deg"}:
        return "axis-angle-deg", list(e["axis"]) + [e["angle_deg"]]
    raise InputError(f"{where}: unrecognized keys {sorted(e)}; use quaternion, matrix, or axis with "
                     "angle / angle_deg (plus an optional weight)")


def _read_json(path: Path, text: str, fmt_hint: Optional[str]) -> RotationFile:
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(f"{path}:{exc.lineno}: invalid JSON: {exc.msg}") from None
    if isinstance(doc, dict):
        if "rotations" not in doc:
            raise InputError(f"{path}:1: a JSON object needs a \"rotations\" list")
        entries, top_w = doc["rotations"], doc.get("weights")
    else:
        entries, top_w = doc, None
    if not isinstance(entries, list) or not entries:
        raise InputError(f"{path}: \"rotations\" must be a non-empty list")
    lines = _element_lines(text, doc)
    lines += [0] * (len(entries) - len(lines))
    R, w, fmt = [], [], None
    for i, e in enumerate(entries):
        where = f"{path}:{lines[i]}" if lines[i] else f"{path}: rotations[{i}]"
        f, vals = _entry_format(e, where)
        if fmt_hint == "axis-angle" and f == "quaternion" and isinstance(e, list):
            f = "axis-angle"
        if fmt is None:
            fmt = f
        elif f != fmt:
            raise InputError(f"{where}: {f} after {fmt} entries; use one representation in a file")
        try:
            vals = [float(v) for v in vals]
        except (TypeError, ValueError):
            raise InputError(f"{where}: the {f} values must be numbers") from None
        if len(vals) != len(COLUMNS[f]):
            raise InputError(f"{where}: {len(vals)} numbers for a {f}, expected {len(COLUMNS[f])}")
        R.append(to_matrix(vals, f, where))
        if isinstance(e, dict) and "weight" in e:
            w.append(_weight(e["weight"], where))
    if w and len(w) != len(entries):
        raise InputError(f"{path}: {len(w)} of {len(entries)} entries have a weight; give all or none")
    if top_w is not None:
        if w:
            raise InputError(f"{path}: weights given both per entry and as \"weights\"; keep one")
        if not isinstance(top_w, list) or len(top_w) != len(entries):
            raise InputError(f"{path}: \"weights\" must be a list of {len(entries)} numbers")
        w = [_weight(x, f"{path}: weights[{i}]") for i, x in enumerate(top_w)]
    return _finish(path, np.array(R), np.array(w) if w else None, fmt, "json", lines)


def read_rotations(path: Path, fmt: Optional[str] = None) -> RotationFile:
    """Read a CSV or JSON rotation file (see the module docstring); InputError with file:line."""
    path = Path(path)
    if fmt is not None and fmt not in FORMATS:
        raise InputError(f"--format {fmt!r}: choose one of {', '.join(FORMATS)}")
    try:
        text = path.read_text()
    except OSError as exc:
        raise InputError(f"{path}: cannot read the file ({exc.strerror})") from None
    if path.suffix.lower() == ".json" or text.lstrip()[:1] in ("{", "["):
        return _read_json(path, text, fmt)
    return _read_csv(path, text, fmt)


def format_rotation(R: np.ndarray, fmt: str, kind: str) -> str:
    """The mean as printed by ``rotations mean``: a CSV header and row, or a JSON object."""
    vals = [0.0 if abs(v) < 1e-12 else v for v in from_matrix(R, fmt)]
    if kind == "json":
        if fmt == "quaternion":
            obj = {"quaternion": vals}
        elif fmt == "matrix":
            obj = {"matrix": [vals[0:3], vals[3:6], vals[6:9]]}
        else:
            obj = {"axis": vals[:3], ("angle_deg" if fmt.endswith("deg") else "angle"): vals[3]}
        return json.dumps(obj)
    return ",".join(COLUMNS[fmt]) + "\n" + ",".join(f"{v:.12g}" for v in vals)


# ------------------------------------------------------------------ commands
@app.command()
def mean(file: Path = typer.Argument(..., help="rotations as CSV or JSON (see docs/rotations.md)"),
         segments: int = typer.Option(8, "-n", "--segments", help="segments per discrete geodesic"),
         fmt: Optional[str] = typer.Option(None, "--format",
                                           help="quaternion | matrix | axis-angle (headerless CSV)"),
         solver: str = typer.Option("clarabel", help="step backend: clarabel, admm, cvxpy[:SOLVER]"),
         verbose: bool = typer.Option(False, "-v", "--verbose", help="diagnostics on stderr")):
    """Print the approximate weighted Karcher mean of the rotations in FILE (eq. 22)."""
    from ..rotations import antipodal_pair, karcher_mean

    data = read_rotations(file, fmt)
    keep = np.flatnonzero(data.weights > 0) if data.weights is not None else np.arange(len(data.R))
    pair = antipodal_pair(data.R[keep]) if len(keep) > 1 else None
    if pair is not None:
        a, b = (data.lines[keep[p]] for p in pair)
        raise InputError(f"{file}:{b}: this rotation and the one on line {a} are antipodal (dist ≈ π); "
                         "their mean is not unique: keep the rotations within a ball of diameter < π")
    res = karcher_mean(data.R, data.weights, segments, solver=solver)
    typer.echo(format_rotation(res.mean, data.fmt, data.kind))
    if verbose:
        typer.echo(f"k={len(res.kept)} n={segments} energy={res.energy:.8g} so3_error={res.so3_error:.3g} "
                   f"radius={res.radius:.6g} unique={res.unique} rounds={res.rounds}", err=True)


DEFAULT_CORNERS_DEG = ((0, 0, 0), (0, 0, 100), (0, 80, 0), (0, 80, 100))


def default_corners() -> np.ndarray:
    """Four corners [top-left, top-right, bottom-left, bottom-right]: a tilted box T, Rz(100°)T,
    Ry(80°)T and Rz(100°)Ry(80°)T, so the top border is an in-plane (world z) rotation."""
    T = Rotation.from_euler("xyz", [35, -20, 10], degrees=True).as_matrix()
    Rz = Rotation.from_euler("z", 100, degrees=True).as_matrix()
    Ry = Rotation.from_euler("y", 80, degrees=True).as_matrix()
    return np.stack([T, Rz @ T, Ry @ T, Rz @ Ry @ T])


def bilinear_weights(size: int) -> np.ndarray:
    """Weights ``(size, size, 4)`` of the corners at grid cell (row r, column c)."""
    u = np.linspace(0, 1, size)
    U, V = np.meshgrid(u, u)  # U across the columns, V down the rows
    return np.stack([(1 - U) * (1 - V), U * (1 - V), (1 - U) * V, U * V], axis=-1)


def grid_means(corners: np.ndarray, size: int, n: int, solver="clarabel") -> tuple[np.ndarray, np.ndarray]:
    """Ours and Alexa's blends of ``corners (4,3,3)`` on the bilinear grid, each ``(size, size, 3, 3)``."""
    from ..rotations import karcher_mean, log_linear_blend

    W = bilinear_weights(size)
    ours = np.empty((size, size, 3, 3))
    alexa = np.empty_like(ours)
    for r in range(size):
        for c in range(size):
            ours[r, c] = karcher_mean(corners, W[r, c], n, solver=solver).mean
            alexa[r, c] = log_linear_blend(corners, W[r, c])
    return ours, alexa


def border_errors(corners: np.ndarray, ours: np.ndarray, alexa: np.ndarray) -> dict:
    """Per border of the grid, how far ours and Alexa's blends are from the SO(3) geodesic
    between its two corners: ``{name: (ours_slerp, alexa_slerp, ours_off, alexa_off)}`` in
    radians, the max angle to SLERP at the cell's parameter and the max distance to the
    geodesic curve itself (the off-path deviation the paper's blow-up shows)."""
    from ..rotations import angle, distance_to_geodesic, slerp

    size = ours.shape[0]
    t = np.linspace(0, 1, size)
    border = {"top": (0, 1, (0, slice(None))), "bottom": (2, 3, (-1, slice(None))),
              "left": (0, 2, (slice(None), 0)), "right": (1, 3, (slice(None), -1))}
    out = {}
    for name, (a, b, sl) in border.items():
        g = slerp(corners[a], corners[b], t)
        off = [float(np.max(distance_to_geodesic(X[sl], corners[a], corners[b]))) for X in (ours, alexa)]
        out[name] = (float(np.max(angle(ours[sl], g))), float(np.max(angle(alexa[sl], g))), *off)
    return out


@app.command()
def grid(out: Path = typer.Option(Path("rotations_grid.png"), "-o", "--out", help="output image (PNG)"),
         size: int = typer.Option(5, help="grid cells per side"),
         segments: int = typer.Option(6, "-n", "--segments", help="segments per discrete geodesic"),
         corners: Optional[Path] = typer.Option(None, help="file with 4 rotations: top-left, top-right, "
                                                "bottom-left, bottom-right (default: built in)"),
         solver: str = typer.Option("clarabel", help="step backend")):
    """Draw Figure 11: weighted Karcher means of 4 corner rotations next to Alexa's log-linear blend."""
    if size < 2:
        raise InputError(f"--size {size}: need at least 2 cells per side")
    C = default_corners() if corners is None else read_rotations(corners).R
    if len(C) != 4:
        raise InputError(f"{corners}: {len(C)} rotations, need exactly 4 corners")
    output_file(out)
    ours, alexa = grid_means(C, size, segments, solver)
    err = border_errors(C, ours, alexa)
    draw_grid(out, ours, alexa, err, segments)
    typer.echo(f"wrote {out}")
    typer.echo("max angle (rad) to the border geodesic: at the SLERP parameter | off the curve")
    typer.echo("border     ours      alexa   |    ours      alexa")
    for name, (o, a, oo, ao) in err.items():
        typer.echo(f"{name:7s} {o:9.3g} {a:9.3g}   | {oo:9.3g} {ao:9.3g}")


# ------------------------------------------------------------------ drawing (matplotlib Agg)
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
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(11, 5.6))
    e = err or {}
    mo = max((v[2] for v in e.values()), default=float("nan"))
    ma = max((v[3] for v in e.values()), default=float("nan"))
    _panel(axes[0], ours, f"(a) ours: approximate Karcher mean (n = {n})\n"
           f"borders: max distance to the geodesic {mo:.2g} rad")
    _panel(axes[1], alexa, f"(b) Alexa 2002: exp(Σ w log R)\nborders: max distance to the geodesic {ma:.2g} rad")
    fig.tight_layout()
    Path(out).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    plt.close(fig)


# ------------------------------------------------------------------ documentation figures
def riemannian_karcher_mean(R: np.ndarray, w: np.ndarray, iters: int = 2000) -> np.ndarray:
    """Reference for the docs: M <- M exp(Σ_j w_j log(Mᵀ R^j)) until the step is < 1e-14."""
    w = np.asarray(w, float) / np.sum(w)
    M = R[int(np.argmax(w))].copy()
    for _ in range(iters):
        g = w @ Rotation.from_matrix(np.einsum("ba,kbc->kac", M, R)).as_rotvec()
        M = M @ Rotation.from_rotvec(g).as_matrix()
        if np.linalg.norm(g) < 1e-14:
            break
    return M


def _ball(rng, k: int, radius: float) -> np.ndarray:
    v = rng.normal(size=(k, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    r = radius * rng.uniform(0, 1, size=k) ** (1 / 3)
    return Rotation.random(random_state=rng).as_matrix() @ Rotation.from_rotvec(v * r[:, None]).as_matrix()


@app.command()
def figures(out: Path = typer.Option(Path("docs/img"), "-o", "--out", help="folder for the PNGs"),
            seed: int = typer.Option(0), solver: str = typer.Option("clarabel")):
    """Regenerate docs/img/rotations_*.png and print the tables of docs/rotations.md."""
    import time

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from ..rotations import angle, geodesic, karcher_mean, slerp

    output_dir(out)
    rng = np.random.default_rng(seed)

    typer.echo("### Geodesics vs SLERP (max over the t_i, 5 random pairs per angle)\n")
    typer.echo("| angle | n | max error to SLERP (rad) | speed spread (rad) | so3_error | rounds | seconds |")
    typer.echo("|---|---|---|---|---|---|---|")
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
            typer.echo(f"| {deg}° | {n} | {e:.1e} | {sp_:.1e} | {so3:.1e} | {rounds} | {secs:.3f} |")

    ns = (1, 2, 3, 4, 6, 8, 12, 16)
    typer.echo("\n### Karcher mean vs the Riemannian mean (8 random sets, k in 3..20, ball of diameter 0.95π)\n")
    dists = []
    for _ in range(8):
        k = int(rng.integers(3, 21))
        R = _ball(rng, k, 0.95 * np.pi / 2)
        w = rng.uniform(0.05, 1, size=k)
        M = riemannian_karcher_mean(R, w)
        res = [karcher_mean(R, w, n, solver=solver) for n in ns]
        dists.append([float(angle(r.mean, M)) for r in res])
    D = np.array(dists)
    typer.echo("| n | " + " | ".join(map(str, ns)) + " |")
    typer.echo("|---|" + "---|" * len(ns))
    typer.echo("| median dist (rad) | " + " | ".join(f"{v:.1e}" for v in np.median(D, 0)) + " |")
    typer.echo("| max dist (rad) | " + " | ".join(f"{v:.1e}" for v in D.max(0)) + " |")
    typer.echo("| n² · median dist | " + " | ".join(f"{v:.3f}" for v in np.median(D, 0) * np.array(ns) ** 2) + " |")

    # Figure 10: three rotations, equal weights, 5 links
    R3 = np.stack([Rotation.from_euler("xyz", a, degrees=True).as_matrix()
                   for a in ((80, 10, 0), (-20, 70, 30), (10, -30, -90))])
    rows = []
    for n in ns:
        r = karcher_mean(R3, None, n, solver=solver)
        rows.append((n, r.energy, r.so3_error, r.rounds))
    M3 = riemannian_karcher_mean(R3, np.ones(3) / 3)
    lim3 = float(2 * np.mean(angle(M3[None], R3) ** 2))
    typer.echo("\n### Energy (22a) vs n for the three rotations of Figure 10 (equal weights)\n")
    typer.echo(f"limit 2·Σ w dist(M, R^j)² of the Riemannian mean M: {lim3:.6f}\n")
    typer.echo("| n | energy | limit − energy | so3_error | rounds (n=1, geodesics, joint) |")
    typer.echo("|---|---|---|---|---|")
    for n, en, so3, rd in rows:
        typer.echo(f"| {n} | {en:.6f} | {lim3 - en:.2e} | {so3:.1e} | {rd} |")

    r5 = karcher_mean(R3, None, 5, solver=solver)
    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for j in range(3):
        for i in range(6):
            draw_rotation(ax, closest_rotation(r5.curves[j, i]), (1.2 * i, -1.2 * j), 0.8)
    ax.set_xlim(-0.8, 6.8)
    ax.set_ylim(-3.2, 0.8)
    ax.set_aspect("equal")
    ax.axis("off")
    ax.set_title("Approximate Karcher mean (right column) of the three rotations (left), n = 5;\n"
                 "each row is the discrete geodesic R^j → R*", fontsize=9)
    fig.savefig(out / "rotations_karcher.png", dpi=110, bbox_inches="tight")
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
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
    fig.savefig(out / "rotations_convergence.png", dpi=110)
    plt.close(fig)

    C = default_corners()
    ours, alexa = grid_means(C, 5, 6, solver)
    err = border_errors(C, ours, alexa)
    draw_grid(out / "rotations_grid.png", ours, alexa, err, 6)
    typer.echo("\n### Figure 11 borders (5×5 grid, n = 6): max angle to the border geodesic (rad)\n")
    typer.echo("| border | ours, at the SLERP time | Alexa, at the SLERP time | ours, off the curve | Alexa, off the curve |")
    typer.echo("|---|---|---|---|---|")
    for name, (o, a, oo, ao) in err.items():
        typer.echo(f"| {name} | {o:.1e} | {a:.1e} | {oo:.1e} | {ao:.1e} |")
    typer.echo(f"\nwrote {out}/rotations_grid.png, rotations_karcher.png, rotations_convergence.png")


def main(argv: list[str] | None = None) -> None:
    """Standalone entry (``python -m bsi_icp.commands.rotations``)."""
    from bsi_icp.commands import run_app

    run_app(app, argv, "bsi-icp rotations")


if __name__ == "__main__":
    main()
