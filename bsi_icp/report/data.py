"""What a report reads: the store's rows, and per run its saved outputs.

A run's folder (``output_dir`` relative to the sweep folder) holds ``run.json``,
``per_element.npz`` (per-tet or per-triangle distortions, written by the sweep worker) and
the deformed source mesh; registration runs also hold ``cage_deformed.vtu`` whose cell data
is the fallback for per-tet values.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Optional

import numpy as np

from bsi_icp.sweep.store import Store, open_store

# metric columns shown first, in this order; any other metric follows alphabetically
KEY_METRICS = ("fit_rms", "fit_energy", "isometric_mean", "isometric_max", "scaled_isometric_mean",
               "scaled_isometric_max", "conformal_mean", "conformal_max", "flipped", "certified", "coverage", "surface_folds",
               "self_intersections_new", "confident_fraction", "alignment_margin",
               "gt_mean", "gt_median", "gt_p95", "gt_max", "k_final", "scale")


@dataclass
class SweepData:
    name: str
    root: Path                # the sweep output folder (run folders are relative to it)
    rows: list[dict]          # store rows, JSON columns decoded
    meta: dict

    @property
    def ok(self) -> list[dict]:
        return [r for r in self.rows if r["status"] == "ok"]

    @property
    def methods(self) -> list[str]:
        return sorted({r["method"] for r in self.rows})

    @property
    def pairs(self) -> list[str]:
        return sorted({r["pair"] for r in self.rows})

    def metric_keys(self) -> list[str]:
        keys = set()
        for r in self.rows:
            keys.update(k for k, v in r["metrics"].items() if isinstance(v, (int, float)))
        return [k for k in KEY_METRICS if k in keys] + sorted(keys - set(KEY_METRICS))

    def stage_keys(self) -> list[str]:
        keys = set()
        for r in self.rows:
            keys.update(r["timings"])
        order = ["align", "cage", "hks", "matching", "solve", "metrics"]
        return [k for k in order if k in keys] + sorted(keys - set(order) - {"total"})

    def run_dir(self, row: dict) -> Optional[Path]:
        return self.root / row["output_dir"] if row.get("output_dir") else None


def load(db: str | Path) -> SweepData:
    """Rows and metadata of the store ``db`` (its file or its sweep output folder)."""
    with open_store(db) as store:
        rows = store.rows()
        meta = store.meta()
        root = store.path.parent
    return SweepData(meta.get("name", root.name), root, rows, meta)


def from_store(store: Store) -> SweepData:
    meta = store.meta()
    return SweepData(meta.get("name", store.path.parent.name), store.path.parent, store.rows(), meta)


def per_element(data: SweepData, row: dict) -> Optional[dict[str, np.ndarray]]:
    """Per-element arrays of a run (``per_element.npz``, else cage_deformed.vtu cell data); None if absent."""
    d = data.run_dir(row)
    if d is None:
        return None
    npz = d / "per_element.npz"
    if npz.is_file():
        with np.load(npz, allow_pickle=False) as z:
            return {k: z[k] for k in z.files if k != "element"}
    vtu = d / "cage_deformed.vtu"
    if vtu.is_file():
        import meshio

        m = meshio.read(vtu)
        per = {k: np.concatenate([np.asarray(a, dtype=float).ravel() for a in v]) for k, v in m.cell_data.items()}
        for k in ("isometric", "scaled_isometric", "conformal"):
            if k in per:  # the VTU stores a flipped tet's infinite distortion as -1
                per[k] = np.where(per[k] < 0, np.inf, per[k])
        return per
    return None


def deformed_mesh(data: SweepData, row: dict):
    """``(S, F, D, T, G)``: source, its faces, deformed source, target and its faces; None if unavailable."""
    from bsi_icp.errors import BsiIcpError
    from bsi_icp.sweep.surface import read_surface

    d = data.run_dir(row)
    if d is None:
        return None
    name = None
    rj = d / "run.json"
    if rj.is_file():
        name = json.loads(rj.read_text()).get("deformed")
    if not name:
        suffix = Path(row["source"]).suffix.lower()
        cands = sorted(p.name for p in d.iterdir() if p.suffix.lower() == suffix and not p.name.startswith("cage_"))
        name = cands[0] if cands else None
    if not name or not (d / name).is_file():
        return None
    try:
        S, F = read_surface(row["source"])
        D, _ = read_surface(d / name)
        T, G = read_surface(row["target"])
    except BsiIcpError:
        return None
    if D.shape != S.shape:
        return None
    return S, F, D, T, G


def similarity_fit(X: np.ndarray, Y: np.ndarray) -> np.ndarray:
    """``(4, 4)`` [sR | t], det R = +1, minimizing Σ|sR x_i + t − y_i|² over ``X, Y (n, 3)``
    (Umeyama 1991: R from the SVD of the cross-covariance, s = tr(ΣD) / var X)."""
    mx, my = X.mean(axis=0), Y.mean(axis=0)
    Xc, Yc = X - mx, Y - my
    U, d, Vt = np.linalg.svd(Yc.T @ Xc / len(X))
    e = np.array([1.0, 1.0, np.sign(np.linalg.det(U @ Vt)) or 1.0])
    R = (U * e) @ Vt
    s = float(np.sum(d * e) / max(np.mean(np.sum(Xc * Xc, axis=1)), 1e-300))
    M = np.eye(4)
    M[:3, :3] = s * R
    M[:3, 3] = my - s * R @ mx
    return M


def rest_shape(data: SweepData, row: dict, S: np.ndarray, D: np.ndarray) -> np.ndarray:
    """The rest ``(n, 3)`` against which the deformed source ``D`` of ``row`` is measured.

    A registration run (bsi, baseline) deforms the source *after* a similarity alignment into
    the target's frame, so its rest is the aligned source (the run's ``alignment.txt``; for
    runs saved without it, S when the run had ``align: none``, else the similarity fitted
    from S to D): measured against the raw source, a large rotation alone reverses normals
    and every triangle looks flipped.
    Surface methods (peers) deform the raw source: their rest is S.
    """
    from bsi_icp.sweep.methods import ALIGNMENT_FILE

    d = data.run_dir(row)
    path = d / ALIGNMENT_FILE if d is not None else None
    if path is not None and path.is_file():
        M = np.loadtxt(path).reshape(4, 4)
    elif row.get("element") == "tet" and (row.get("params") or {}).get("align", "similarity") != "none":
        M = similarity_fit(S, D)
    else:
        return S
    return S @ M[:3, :3].T + M[:3, 3]

