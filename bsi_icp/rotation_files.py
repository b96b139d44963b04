"""Rotation files: read a CSV or JSON list of rotations (with weights), write one rotation back.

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
from scipy.spatial.transform import Rotation

from .errors import InputError, read_text
from .sv.polar import closest_rotation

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


def to_matrix(values, fmt: str, where: str) -> np.ndarray:
    """The rotation of ``values`` in representation ``fmt``; InputError naming ``where``."""
    v = np.asarray(values, dtype=float).ravel()
    if not np.all(np.isfinite(v)):
        raise InputError(f"{where}: non-finite value in {list(values)}")
    if fmt == "quaternion":
        big = float(np.abs(v).max())
        if big < 1e-12:
            raise InputError(f"{where}: the quaternion is zero; give a non-zero (qw, qx, qy, qz)")
        v = v / big   # before the norm: squares of components near 1e300 would overflow
        return Rotation.from_quat(np.r_[v[1:], v[0]] / np.linalg.norm(v)).as_matrix()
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
    big = float(np.abs(axis).max())
    norm = big * float(np.linalg.norm(axis / big)) if big > 0 else 0.0   # no overflow at 1e300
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
    text = read_text(path, "rotation file")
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
