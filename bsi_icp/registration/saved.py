"""A registration folder read back: ``load(OUT)`` returns the :class:`RegistrationResult`
(the folder's format: registration.manifest, docs/outputs.md)."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ..errors import InputError
from .manifest import read_manifest


def _cage(path: Path):
    from ..errors import BsiIcpError
    from ..mesh.io import load_tetmesh

    if not path.is_file():
        raise InputError(f"{path}: missing; the registration folder is incomplete")
    try:
        return load_tetmesh(path)
    except BsiIcpError as exc:
        raise InputError(f"{path}: unreadable cage ({exc})") from None


def load(out):
    """The :class:`RegistrationResult` saved in the folder ``out``.

    The cage map and the alignment are read exactly, so ``load(out).transform(P)`` equals the
    saved result's to the last bit. The source and target surfaces are read from the paths
    the folder records when they still exist; otherwise ``source_V`` and ``target_V`` are
    empty ``(0, 3)`` arrays (the map does not need them).

    Parameters
    ----------
    out : str or Path
        A folder written by ``RegistrationResult.save`` / ``bsi-icp register -o``
        (docs/outputs.md).

    Returns
    -------
    RegistrationResult
        ``cage_V, cage_U (n_c, 3)``, ``cage_T (m, 4)``, ``alignment (4, 4)``, ``scale``, the
        deformed source ``deformed_V (n, 3)``, ``metrics``, ``history``, ``config`` and the
        per-tet arrays ``(m,)``.

    Raises
    ------
    InputError
        A folder that is not a complete registration (no ``registration.json``) or whose
        cage files disagree.
    """
    import meshio
    import yaml

    from ..mesh.io import load_surface
    from .result import RegistrationResult

    out = Path(out)
    man = read_manifest(out)
    CV, CT = _cage(out / man["cage_rest"])
    CU, CT2 = _cage(out / man["cage_deformed"])
    if CV.shape != CU.shape or not np.array_equal(CT, CT2):
        raise InputError(f"{out}: cage_rest.vtu and cage_deformed.vtu do not share their vertices and tets")
    per_tet = {k: np.concatenate([np.asarray(a, dtype=float).ravel() for a in v])
               for k, v in meshio.read(out / man["cage_deformed"]).cell_data.items()}
    dpath = out / man["deformed"]
    D = load_surface(dpath, allow_point_cloud=True, repair=False) if dpath.is_file() else None

    def surface(p):
        if p and Path(p).is_file():
            return load_surface(p, allow_point_cloud=True)
        return None

    S, T = surface(man.get("source")), surface(man.get("target"))
    vtu = [m for m in man.get("maps") or [] if m.endswith(".vtu") and (out / m).is_file()]
    per_vertex = {k: np.asarray(v) for k, v in meshio.read(out / vtu[0]).point_data.items()} if vtu else {}
    metrics = _json(out / "metrics.json", {})
    timings = metrics.pop("timings", {}) if isinstance(metrics, dict) else {}
    corr = {}
    if (out / "correspondences.npz").is_file():
        with np.load(out / "correspondences.npz") as z:
            corr = {k: z[k] for k in z.files}
    cfg_path = out / "config.yaml"
    config = yaml.safe_load(cfg_path.read_text()) if cfg_path.is_file() else {}
    empty = np.zeros((0, 3))
    return RegistrationResult(
        method=man.get("method", ""), source_V=S.V if S is not None else empty,
        source_F=D.F if D is not None else (S.F if S is not None else np.zeros((0, 3), np.int64)),
        target_V=T.V if T is not None else empty, target_F=T.F if T is not None else np.zeros((0, 3), np.int64),
        deformed_V=D.V if D is not None else empty, cage_V=CV, cage_U=CU, cage_T=CT,
        alignment=np.asarray(man["alignment"], dtype=float), scale=float(man.get("scale", 1.0)),
        metrics=metrics, history=_json(out / "history.json", []), timings=timings, config=config or {},
        per_tet=per_tet, per_vertex=per_vertex, correspondences=corr,
        source_path=Path(man["source"]) if man.get("source") else None,
        target_path=Path(man["target"]) if man.get("target") else None)


def _json(path: Path, default):
    if not path.is_file():
        return default
    try:
        return json.loads(path.read_text())
    except (UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise InputError(f"{path}: not valid JSON ({exc})") from None
