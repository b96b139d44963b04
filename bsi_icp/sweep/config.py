"""Sweep configuration: a YAML file validated with pydantic before any run starts.

```yaml
name: teeth                      # names the store and the report
output: ../../out/sweeps/teeth   # relative paths are relative to this file
time_limit: 1800                 # seconds per run; a run past it is killed and recorded 'timeout'
seed: 0
dataset:
  folder: ../../../shared/data/teeth
  pattern: "*.off"               # meshes of the folder (glob)
  pairs: within-series           # all | within-series | [{source, target, landmarks?, ground_truth?}, ...]
  ground_truth: none             # none | same-connectivity
methods:
  - name: bsi                    # label in the store and the report (unique)
    kind: bsi                    # method kind (bsi_icp.sweep.methods.KINDS); defaults to name
    params: {k_max: 3.0}         # fixed parameters
    grid: {delta: [0.1, 0.2]}    # every combination of the listed values is a run
```

Every wrong field or value raises :class:`bsi_icp.errors.ConfigError` whose message starts
with ``file:line: field``.
"""

from __future__ import annotations

import itertools
import os
from pathlib import Path
from typing import Annotated, Any, Literal, Optional, Union

from pydantic import (ConfigDict, Field, PrivateAttr, StrictFloat, StrictInt, StrictStr, TypeAdapter,
                      ValidationError, field_validator)

from bsi_icp.config_io import StrictModel as _Strict
from bsi_icp.config_io import field_name, line_of, parse_yaml
from bsi_icp.errors import ConfigError
from bsi_icp.sweep import methods as _methods

MESH_SUFFIXES = (".off", ".obj", ".ply", ".stl")


class PairSpec(_Strict):
    """One explicit pair; paths are relative to the dataset folder."""
    source: StrictStr
    target: StrictStr
    landmarks: Optional[StrictStr] = None
    ground_truth: Optional[StrictStr] = None   # 'same-connectivity' or a file of target positions


class Dataset(_Strict):
    folder: StrictStr
    pattern: StrictStr = "*"
    pairs: Union[Literal["all", "within-series"], list[PairSpec]] = "all"
    ground_truth: Literal["none", "same-connectivity"] = "none"


class MethodSpec(_Strict):
    name: StrictStr = Field(min_length=1, pattern=r"^[A-Za-z0-9_.+-]+$")
    kind: Optional[StrictStr] = None
    params: dict[StrictStr, Any] = Field(default_factory=dict)
    grid: dict[StrictStr, list[Any]] = Field(default_factory=dict)

    @property
    def kind_name(self) -> str:
        return self.kind or self.name


class SweepConfig(_Strict):
    name: StrictStr = Field(min_length=1, pattern=r"^[A-Za-z0-9_.+-]+$")
    output: StrictStr
    dataset: Dataset
    methods: list[MethodSpec] = Field(min_length=1)
    time_limit: Union[StrictFloat, StrictInt] = Field(default=3600, gt=0)
    seed: StrictInt = 0

    @field_validator("methods")
    @classmethod
    def _unique_names(cls, v: list[MethodSpec]) -> list[MethodSpec]:
        seen = set()
        for m in v:
            if m.name in seen:
                raise ValueError(f"method name {m.name!r} is used twice; give each method a unique name")
            seen.add(m.name)
        return v

    # set by load(): where the file lives, so relative paths resolve against it
    _base: Path = PrivateAttr(default=Path("."))
    _path: Path = PrivateAttr(default=Path("<memory>"))

    @property
    def base(self) -> Path:
        return self._base

    @property
    def path(self) -> Path:
        return self._path

    def resolve(self, p: str, under: Optional[Path] = None) -> Path:
        q = Path(os.path.expandvars(os.path.expanduser(p)))
        return q if q.is_absolute() else ((under or self.base) / q).resolve()

    @property
    def folder(self) -> Path:
        return self.resolve(self.dataset.folder)

    @property
    def output_dir(self) -> Path:
        return self.resolve(self.output)


def dataset_meshes(cfg: SweepConfig) -> list[Path]:
    """Mesh files of the dataset folder matching its pattern, sorted by name."""
    return sorted(p for p in cfg.folder.glob(cfg.dataset.pattern)
                  if p.is_file() and p.suffix.lower() in MESH_SUFFIXES)


def grid_points(params: dict, grid: dict) -> list[dict]:
    """Every combination of the grid values over the fixed params, in config order."""
    keys = list(grid)
    return [{**params, **dict(zip(keys, combo))} for combo in itertools.product(*(grid[k] for k in keys))]


def _fail(path: Path, root, loc, msg: str) -> ConfigError:
    return ConfigError(f"{path}:{line_of(root, loc)}: {field_name(loc)}: {msg}")


def _pydantic_msg(err: dict) -> str:
    msg = err["msg"]
    if err["type"] == "extra_forbidden":
        msg = "unknown field; remove it or fix its spelling"
    elif err["type"] == "missing":
        msg = "required field is missing"
    return msg


def load(path: str | Path) -> SweepConfig:
    """Read, validate and resolve a sweep config; ConfigError names ``file:line: field`` on any error."""
    path = Path(path)
    data, root = parse_yaml(path, "sweep config")
    if not isinstance(data, dict):
        raise ConfigError(f"{path}:1: <document>: a sweep config is a mapping with name, output, dataset, methods")
    try:
        cfg = SweepConfig.model_validate(data)
    except ValidationError as e:
        err = e.errors()[0]
        loc = tuple(p for p in err["loc"] if not (isinstance(p, str) and p.startswith(("list[", "literal[", "function-"))))
        raise _fail(path, root, loc, _pydantic_msg(err)) from None
    cfg._base = path.resolve().parent
    cfg._path = path
    check(cfg, root)
    return cfg


def check(cfg: SweepConfig, root=None) -> None:
    """Semantic checks pydantic cannot do alone: dataset files exist, method kinds are known
    and installed, parameters and every grid value have the right type and range."""
    path = cfg.path
    folder = cfg.folder
    if not folder.is_dir():
        raise _fail(path, root, ("dataset", "folder"), f"folder {folder} does not exist; fix the path (relative to the config file)")
    if isinstance(cfg.dataset.pairs, list):
        for i, pair in enumerate(cfg.dataset.pairs):
            for key in ("source", "target", "landmarks", "ground_truth"):
                val = getattr(pair, key)
                if val is None or (key == "ground_truth" and val == "same-connectivity"):
                    continue
                if not cfg.resolve(val, folder).is_file():
                    raise _fail(path, root, ("dataset", "pairs", i, key), f"file {cfg.resolve(val, folder)} does not exist")
    else:
        if len(dataset_meshes(cfg)) < 2:
            raise _fail(path, root, ("dataset", "pattern"),
                        f"fewer than 2 meshes ({', '.join(MESH_SUFFIXES)}) match {cfg.dataset.pattern!r} in {folder}")
    for i, m in enumerate(cfg.methods):
        try:
            kind = _methods.kind_of(m.kind_name)
        except KeyError:
            field = "kind" if m.kind else "name"
            raise _fail(path, root, ("methods", i, field),
                        f"unknown method {m.kind_name!r}; choose from {', '.join(_methods.KINDS)} "
                        "or python:module:function") from None
        missing = _methods.missing_requirements(kind)
        if missing:
            raise _fail(path, root, ("methods", i, "kind" if m.kind else "name"),
                        f"method {kind.name!r} needs {', '.join(missing)}, which is not installed"
                        + (" (pip install 'bsi-icp[peers]')" if kind.element == "triangle"
                           and not kind.name.startswith("python:") else ""))
        _check_params(path, root, i, kind, m)


def _field_adapter(model, key: str) -> TypeAdapter:
    """Strict validator of one field of ``model`` (type and range, no cross-field rules):
    a grid value of the wrong type fails here even where the model itself would coerce it."""
    info = model.model_fields[key]
    return TypeAdapter(Annotated[info.annotation, info], config=ConfigDict(strict=True))


def _check_params(path, root, i: int, kind, m: MethodSpec) -> None:
    model = kind.params
    fields = kind.field_names()
    strict_fields = model is not _methods.PluginParams
    for key in list(m.params) + list(m.grid):
        where = "params" if key in m.params else "grid"
        if key in _methods.RESERVED and strict_fields:
            raise _fail(path, root, ("methods", i, where, key),
                        f"{key!r} is set by the sweep (method kind, dataset landmarks, seed); remove it")
        if strict_fields and key not in fields:
            raise _fail(path, root, ("methods", i, where, key),
                        f"unknown parameter {key!r} for method {kind.name!r}; valid: {', '.join(fields)}")
    for key, v in m.params.items():
        if strict_fields:
            try:
                _field_adapter(model, key).validate_python(v)
            except ValidationError as e:
                err = e.errors()[0]
                raise _fail(path, root, ("methods", i, "params", key, *err["loc"]),
                            f"{_pydantic_msg(err)} (got {v!r})") from None
    for key, values in m.grid.items():
        if not values:
            raise _fail(path, root, ("methods", i, "grid", key), "empty grid; list at least one value")
        if key in m.params:
            raise _fail(path, root, ("methods", i, "grid", key), f"{key!r} is also in params; keep it in one place")
        if len(set(map(repr, values))) != len(values):
            raise _fail(path, root, ("methods", i, "grid", key), "a value is listed twice")
        if strict_fields:
            adapter = _field_adapter(model, key)
            for j, v in enumerate(values):
                try:
                    adapter.validate_python(v)
                except ValidationError as e:
                    err = e.errors()[0]
                    raise _fail(path, root, ("methods", i, "grid", key, j), f"{_pydantic_msg(err)} (got {v!r})") from None
    # cross-field rules (e.g. lambda_r_min <= lambda_r_max) on every grid point
    for point in grid_points(m.params, m.grid):
        try:
            model.model_validate(point)
        except ValidationError as e:
            err = e.errors()[0]
            where = "grid" if m.grid else "params"
            raise _fail(path, root, ("methods", i, where, *err["loc"]),
                        f"{err['msg']} (at {', '.join(f'{k}={v!r}' for k, v in point.items())})") from None
