"""Expand a validated sweep config into its runs: pairs × methods × parameter grid.

A run is identified by ``run_key = sha256(source | target | method | params_hash | seed)``,
with source and target relative to the dataset folder (so a moved dataset keeps its store)
and ``params_hash = sha256(canonical JSON of kind and resolved parameters)``. The key is the
store's primary key: a run is recorded at most once.
"""

from __future__ import annotations

import hashlib
import itertools
import json
import re
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Optional

from bsi_icp.errors import ConfigError
from bsi_icp.sweep.config import SweepConfig, dataset_meshes, grid_points


@dataclass(frozen=True)
class RunSpec:
    """Everything a worker needs for one run (JSON-serializable through :meth:`to_dict`)."""
    run_key: str
    pair: str              # "a10->a13"
    source: str            # absolute paths
    target: str
    ground_truth: Optional[str]   # None | 'same-connectivity' | path
    landmarks: Optional[str]
    method: str            # label
    kind: str
    params: dict
    params_hash: str
    seed: int
    out_rel: str           # output folder relative to the sweep output

    def to_dict(self) -> dict:
        return asdict(self)


def series_of(stem: str) -> str:
    """Series of a mesh name: its leading letters (``a10`` -> ``a``, ``j02`` -> ``j``)."""
    m = re.match(r"[A-Za-z]+", stem)
    return m.group(0) if m else ""


def canonical(obj) -> str:
    return json.dumps(obj, sort_keys=True, separators=(",", ":"), default=str)


def params_hash(kind: str, params: dict) -> str:
    return hashlib.sha256(canonical({"kind": kind, "params": params}).encode()).hexdigest()[:16]


def _pairs(cfg: SweepConfig) -> list[tuple[Path, Path, Optional[str], Optional[str]]]:
    folder = cfg.folder
    ds = cfg.dataset
    if isinstance(ds.pairs, list):
        out = []
        for p in ds.pairs:
            gt = p.ground_truth
            if gt is not None and gt != "same-connectivity":
                gt = str(cfg.resolve(gt, folder))
            elif gt is None and ds.ground_truth == "same-connectivity":
                gt = "auto"
            out.append((cfg.resolve(p.source, folder), cfg.resolve(p.target, folder), gt,
                        str(cfg.resolve(p.landmarks, folder)) if p.landmarks else None))
        return out
    meshes = dataset_meshes(cfg)
    gt = "auto" if ds.ground_truth == "same-connectivity" else None
    return [(a, b, gt, None) for a, b in itertools.permutations(meshes, 2)
            if ds.pairs == "all" or series_of(a.stem) == series_of(b.stem)]


def _connectivity_key(path: Path, cache: dict):
    if path not in cache:
        from bsi_icp.sweep.surface import read_surface

        V, F = read_surface(path)
        cache[path] = (V.shape[0], hashlib.sha256(F.tobytes()).hexdigest())
    return cache[path]


def plan(cfg: SweepConfig) -> list[RunSpec]:
    """All runs of the sweep, in a stable order (pairs, then methods, then grid points).

    Ground truth ``auto`` (dataset-level ``same-connectivity``) is kept for the pairs whose
    meshes share connectivity and dropped for the others; an explicit per-pair
    ``same-connectivity`` that does not hold is a ConfigError.
    """
    from bsi_icp.sweep import methods as M

    folder = cfg.folder
    cache: dict = {}
    runs = []
    for src, tgt, gt, lm in _pairs(cfg):
        if gt in ("auto", "same-connectivity"):
            same = _connectivity_key(src, cache) == _connectivity_key(tgt, cache)
            if not same and gt == "same-connectivity":
                raise ConfigError(f"{cfg.path}: dataset.pairs: {src.name} and {tgt.name} do not share connectivity; "
                                  "remove ground_truth for this pair")
            gt = "same-connectivity" if same else None
        pair = f"{src.stem}->{tgt.stem}"
        rel = [str(p.relative_to(folder)) if p.is_relative_to(folder) else str(p) for p in (src, tgt)]
        for m in cfg.methods:
            kind = M.kind_of(m.kind_name)
            for point in grid_points(m.params, m.grid):
                params = kind.params.model_validate(point).model_dump(mode="json", exclude_unset=True)
                ph = params_hash(kind.name, params)
                key = hashlib.sha256("|".join([rel[0], rel[1], m.name, ph, str(cfg.seed)]).encode()).hexdigest()[:20]
                out_rel = f"runs/{src.stem}__{tgt.stem}/{m.name}-{ph[:8]}"
                runs.append(RunSpec(key, pair, str(src), str(tgt), gt, lm, m.name, kind.name, params, ph,
                                    cfg.seed, out_rel))
    keys = [r.run_key for r in runs]
    if len(set(keys)) != len(keys):
        raise ConfigError(f"{cfg.path}: the sweep lists the same (pair, method, parameters) twice; remove the duplicate")
    return runs
