"""Files of points that are not surfaces: CSV point lists and landmark lists (``bsi-icp apply``).

CSV of points: one point per line, comma separated; an optional header line (its first field
not a number). With a header naming columns ``x``, ``y`` and ``z`` (any case) those are the
coordinates and the other columns are carried to the output unchanged; without one every line
has exactly 3 numbers.

Landmark file (``.txt``, ``#`` comments and blank lines skipped, commas or spaces between
fields), one landmark per line:

* ``i``: vertex i of the input side's surface (the source; the target with ``--inverse``);
* ``x y z``: a point;
* ``s t`` or ``s x y z``: the landmark pairs of ``register --landmarks`` (source vertex s,
  target vertex t or target point): the source vertex is mapped, and the target is the
  reference it is compared with; with ``--inverse`` the other way round.

Indices are 0-based, in the file's vertex numbering.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError


def _text(path: Path, kind: str) -> str:
    if not path.is_file():
        raise InputError(f"{path}: {kind} file not found")
    try:
        return path.read_text()
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text file; a {kind} file is text") from None


def data_lines(path, text: str):
    """``(line number, "path:line", fields)`` of each line of ``text`` with data: ``#`` starts a
    comment, fields are separated by spaces or commas, blank lines are skipped."""
    for no, raw in enumerate(text.splitlines(), start=1):
        data = raw.split("#", 1)[0].strip()
        if data:
            yield no, f"{path}:{no}", data.replace(",", " ").split()


def _number(s: str) -> float | None:
    try:
        return float(s)
    except ValueError:
        return None


@dataclass
class PointTable:
    """CSV points: ``points (n, 3)``, the header (None without one), the columns of x, y, z,
    and every row's fields ``rows`` (to write the other columns back)."""

    points: np.ndarray
    header: list[str] | None
    xyz_columns: tuple[int, int, int]
    rows: list[list[str]]


def read_points_csv(path) -> PointTable:
    """Read a CSV of points (module doc); InputError naming file:line for a bad line."""
    path = Path(path)
    lines = [(no, line) for no, line in enumerate(_text(path, "CSV").splitlines(), start=1) if line.strip()]
    if not lines:
        raise InputError(f"{path}: no points in the file")
    parsed = [(no, [f.strip() for f in next(csv.reader(io.StringIO(line)))]) for no, line in lines]
    header, cols = None, (0, 1, 2)
    if _number(parsed[0][1][0]) is None:
        header = parsed[0][1]
        low = [h.lower() for h in header]
        if all(c in low for c in "xyz"):
            cols = (low.index("x"), low.index("y"), low.index("z"))
        elif len(header) != 3:
            raise InputError(f"{path}:{parsed[0][0]}: header names no x, y, z columns and has {len(header)} "
                             f"fields; name the coordinate columns x, y, z or give 3 columns")
        parsed = parsed[1:]
    width = len(header) if header else 3
    P, rows = np.empty((len(parsed), 3)), []
    for r, (no, fields) in enumerate(parsed):
        if len(fields) != width:
            raise InputError(f"{path}:{no}: expected {width} fields{' (x, y, z)' if width == 3 else ''}, "
                             f"got {len(fields)}")
        for c, col in enumerate(cols):
            v = _number(fields[col])
            if v is None or not np.isfinite(v):
                raise InputError(f"{path}:{no}: coordinate '{fields[col]}' is not a finite number")
            P[r, c] = v
        rows.append(fields)
    if not len(P):
        raise InputError(f"{path}: no points in the file (a header only)")
    return PointTable(P, header, cols, rows)


def write_points_csv(path, P: np.ndarray, table: PointTable | None = None, extra: dict | None = None) -> None:
    """Write ``P (n, 3)`` as CSV with a header, atomic. With ``table`` its other columns are kept
    (x, y, z replaced); ``extra`` adds columns ``name -> (n,)``."""
    from ..atomic import atomic_path

    extra = extra or {}
    if table is not None and table.header is not None:
        header = list(table.header)
        rows = [list(r) for r in table.rows]
    else:
        header, rows = ["x", "y", "z"], [["", "", ""] for _ in range(len(P))]
    cols = table.xyz_columns if table is not None else (0, 1, 2)
    for r, row in enumerate(rows):
        for c, col in enumerate(cols):
            row[col] = repr(float(P[r, c]))
    for name, vals in extra.items():
        header.append(name)
        for row, v in zip(rows, vals):
            row.append(_cell(v))
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(header)
    w.writerows(rows)
    with atomic_path(path) as tmp:
        tmp.write_text(buf.getvalue())


def _cell(v) -> str:
    if isinstance(v, (bool, np.bool_)):
        return str(int(v))
    if isinstance(v, (int, np.integer)):
        return str(int(v))
    return repr(float(v))


@dataclass
class LandmarkPoints:
    """Landmarks read for mapping: ``line (L,)`` file lines, ``points (L, 3)`` on the input
    side, ``vertex (L,)`` their input-side vertex (−1: coordinates given), ``reference (L, 3)``
    the other side's point the file pairs them with (NaN: none), ``reference_vertex (L,)``
    (−1: none or coordinates)."""

    line: np.ndarray
    points: np.ndarray
    vertex: np.ndarray
    reference: np.ndarray
    reference_vertex: np.ndarray


def read_landmark_points(path, inverse: bool, surface=None, other=None) -> LandmarkPoints:
    """Read a landmark file (module doc). ``surface``/``other``: callables returning the
    vertices ``(n, 3)`` of the input side's / the other side's surface, called only when an
    index needs them (they may raise InputError when the surface is unavailable)."""
    path = Path(path)
    cache = {}

    def verts(which):
        if which not in cache:
            cache[which] = np.asarray((surface if which == "in" else other)(), dtype=float)
        return cache[which]

    def vertex(tok, which, where, role):
        try:
            i = int(tok)
        except ValueError:
            raise InputError(f"{where}: {role} vertex '{tok}' is not an integer") from None
        V = verts(which)
        if not 0 <= i < len(V):
            raise InputError(f"{where}: {role} vertex {i} is outside 0..{len(V) - 1}")
        return i, V[i]

    def point(toks, where):
        xyz = [_number(t) for t in toks]
        if any(v is None for v in xyz) or not np.all(np.isfinite(xyz)):
            raise InputError(f"{where}: point '{' '.join(toks)}' is not 3 finite numbers")
        return np.array(xyz, float)

    src_role, tgt_role = ("target", "source") if inverse else ("source", "target")
    out = {"line": [], "points": [], "vertex": [], "reference": [], "reference_vertex": []}
    for no, where, tok in data_lines(path, _text(path, "landmark")):
        ref, ref_v = np.full(3, np.nan), -1
        if len(tok) == 1:
            v, p = vertex(tok[0], "in", where, src_role)
        elif len(tok) == 3:
            v, p = -1, point(tok, where)
        elif len(tok) in (2, 4):
            # register's pairs: field 1 is the source vertex, the rest the target
            first, rest = tok[0], tok[1:]
            if not inverse:
                v, p = vertex(first, "in", where, "source")
                ref_v, ref = vertex(rest[0], "other", where, "target") if len(rest) == 1 else (-1, point(rest, where))
            else:
                v, p = vertex(rest[0], "in", where, "target") if len(rest) == 1 else (-1, point(rest, where))
                ref_v, ref = vertex(first, "other", where, "source")
        else:
            raise InputError(f"{where}: expected 'vertex', 'x y z', 'source_vertex target_vertex' or "
                             f"'source_vertex x y z', got {len(tok)} fields")
        for k, val in zip(out, (no, p, v, ref, ref_v)):
            out[k].append(val)
    if not out["line"]:
        raise InputError(f"{path}: no landmarks in the file")
    return LandmarkPoints(np.array(out["line"]), np.array(out["points"], float).reshape(-1, 3),
                          np.array(out["vertex"], np.int64), np.array(out["reference"], float).reshape(-1, 3),
                          np.array(out["reference_vertex"], np.int64))
