"""``registration.json``: the file that marks a registration folder and holds what its other
files do not: the alignment (4×4, source frame → rest-cage frame, floats written with 17
significant digits so that they are read back to the last bit), the paths of the source and
the target, and the names of the deformed-source and per-vertex map files. The folder's
format is documented in docs/outputs.md.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError

FORMAT = "bsi-icp registration"
VERSION = 1


def manifest(result, deformed_name: str, maps: str | None = None) -> dict:
    """The content of ``registration.json`` for ``result`` (``maps``: the stem of the
    per-vertex map files, ``.ply`` and ``.vtu``)."""
    def where(p):
        return str(Path(p).resolve()) if p is not None else None

    return {"format": FORMAT, "version": VERSION, "method": result.method,
            "alignment": np.asarray(result.alignment, dtype=float).tolist(), "scale": float(result.scale),
            "source": where(result.source_path), "target": where(result.target_path),
            "deformed": deformed_name, "maps": [f"{maps}.ply", f"{maps}.vtu"] if maps else [],
            "cage_rest": "cage_rest.vtu", "cage_deformed": "cage_deformed.vtu"}


def read_manifest(out) -> dict:
    """``registration.json`` of the folder ``out``; InputError when ``out`` is not a registration."""
    out = Path(out)
    if not out.is_dir():
        raise InputError(f"{out}: not a registration folder (no such folder); give the -o folder of a "
                         f"'bsi-icp register' run")
    path = out / "registration.json"
    if not path.is_file():
        raise InputError(f"{out}: not a registration folder (no registration.json); give the -o folder of a "
                         f"'bsi-icp register' run (folders written before registration.json existed need a re-run)")
    try:
        man = json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
    if not isinstance(man, dict) or man.get("format") != FORMAT:
        raise InputError(f"{path}: not a bsi-icp registration manifest (format field is not {FORMAT!r})")
    if man.get("version") != VERSION:
        raise InputError(f"{path}: registration format version {man.get('version')!r}; this bsi-icp reads {VERSION}")
    M = np.asarray(man.get("alignment"), dtype=float)
    if M.shape != (4, 4) or not np.isfinite(M).all() or abs(np.linalg.det(M[:3, :3])) == 0:
        raise InputError(f"{path}: field alignment: expected an invertible 4x4 matrix")
    return man
