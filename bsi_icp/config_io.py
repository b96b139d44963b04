"""YAML configs validated by pydantic, with errors that name the file, the line and the field.

``load_config(path, Model)`` parses the YAML, remembers the line of every key, validates
with the pydantic ``Model`` and raises :class:`ConfigError` ``"FILE:LINE: field a.b: message"``.
"""

from __future__ import annotations

from pathlib import Path
from typing import TypeVar

import yaml
from pydantic import BaseModel, ValidationError

from .errors import ConfigError, InputError

M = TypeVar("M", bound=BaseModel)


def _lines(node, path=(), out=None) -> dict:
    """Map key paths (tuples of str/int) to 1-based line numbers of a composed YAML node."""
    out = {} if out is None else out
    out.setdefault(path, node.start_mark.line + 1)
    if isinstance(node, yaml.MappingNode):
        for k, v in node.value:
            p = path + (str(k.value),)
            out[p] = k.start_mark.line + 1
            _lines(v, p, out)
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            p = path + (i,)
            out[p] = v.start_mark.line + 1
            _lines(v, p, out)
    return out


def read_yaml(path: str | Path) -> tuple[dict, dict]:
    """(data, line map) of a YAML mapping file; InputError/ConfigError on unreadable input."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: config file not found")
    text = path.read_text()
    try:
        node = yaml.compose(text)
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        line = f":{mark.line + 1}" if mark is not None else ""
        raise ConfigError(f"{path}{line}: not valid YAML ({getattr(exc, 'problem', exc)})") from None
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}:1: the config must be a mapping of fields, got {type(data).__name__}")
    return data, (_lines(node) if node is not None else {})


def validation_message(exc: ValidationError, path, lines: dict) -> str:
    """The first pydantic error as ``FILE:LINE: field a.b: message``."""
    err = exc.errors()[0]
    loc = tuple(str(x) if not isinstance(x, int) else x for x in err["loc"])
    line = None
    for n in range(len(loc), -1, -1):
        if loc[:n] in lines:
            line = lines[loc[:n]]
            break
    field = ".".join(str(x) for x in loc) or "(top)"
    where = f"{path}:{line}" if line else str(path)
    more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
    return f"{where}: field {field}: {err['msg']}{more}"


def load_config(path: str | Path, model: type[M], overrides: dict | None = None) -> M:
    """Parse and validate a YAML config file; CLI ``overrides`` are applied on top."""
    data, lines = read_yaml(path)
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        raise ConfigError(validation_message(exc, path, lines)) from None
