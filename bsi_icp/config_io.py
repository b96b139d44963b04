"""YAML configs validated by pydantic, with errors that name the file, the line and the field.

The document is composed into PyYAML's node tree (which carries start marks) and then
constructed into plain Python data; :func:`line_of` walks the node tree along a pydantic error
location (keys and list indices) and returns the 1-based line of the deepest node it reaches.
A key given twice in one mapping is an error (YAML would silently keep the last).

``load_config(path, Model)`` parses the YAML, validates with the pydantic ``Model`` and raises
:class:`ConfigError` ``"FILE:LINE: field a.b: message"``; the sweep config
(:mod:`bsi_icp.sweep.config`) uses :func:`parse_yaml`, :func:`line_of` and :func:`field_name`.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any, Sequence, TypeVar

import yaml
from pydantic import BaseModel, ConfigDict, ValidationError

from .errors import ConfigError, InputError, read_text

M = TypeVar("M", bound=BaseModel)
_UNION_TAG = re.compile(r"^(function-\w+\[.*\]|[A-Z]\w*)$")   # pydantic's names of union members


class StrictModel(BaseModel):
    """Base of every config model: an unknown (e.g. misspelt) field is an error, not ignored."""

    model_config = ConfigDict(extra="forbid")


def parse_yaml(path: str | Path, what: str = "config") -> tuple[Any, yaml.Node | None]:
    """Parse ``path``: ``(data, root node)``. Unreadable files, syntax errors and keys given twice
    raise ConfigError naming the file (and line); ``what`` names the file in the message."""
    path = Path(path)
    try:
        text = read_text(path, what)   # a binary file is named, not a UnicodeDecodeError
    except InputError as e:
        raise ConfigError(str(e)) from None
    try:
        loader = yaml.SafeLoader(text)   # its reader refuses control characters at once
    except yaml.YAMLError as e:
        raise ConfigError(f"{path}: invalid YAML: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = mark.line + 1 if mark is not None else 1
        raise ConfigError(f"{path}:{line}: invalid YAML: {e.problem or e}") from None
    except yaml.YAMLError as e:   # the reader's: a character YAML does not allow (control bytes)
        raise ConfigError(f"{path}: invalid YAML: {str(e).splitlines()[0] if str(e) else type(e).__name__}") from None
    finally:
        loader.dispose()
    _no_duplicate_keys(path, node, ())
    return data, node


def _no_duplicate_keys(path: Path, node, loc: tuple) -> None:
    """YAML lets a later key silently replace an earlier one; in a config that hides mistakes."""
    if isinstance(node, yaml.MappingNode):
        seen = set()
        for k, v in node.value:
            if k.value in seen:
                raise ConfigError(f"{path}:{k.start_mark.line + 1}: {field_name(loc + (k.value,))}: "
                                  "key given twice; keep one")
            seen.add(k.value)
            _no_duplicate_keys(path, v, loc + (k.value,))
    elif isinstance(node, yaml.SequenceNode):
        for i, v in enumerate(node.value):
            _no_duplicate_keys(path, v, loc + (i,))


def line_of(root: yaml.Node | None, loc: Sequence[str | int]) -> int:
    """1-based line of the node at ``loc`` (or of its deepest existing ancestor); 1 if none."""
    node = root
    line = node.start_mark.line + 1 if node is not None else 1
    for part in loc:
        if isinstance(node, yaml.MappingNode):
            nxt = None
            for k, v in node.value:
                if k.value == str(part):
                    nxt = v
                    line = k.start_mark.line + 1
                    break
            if nxt is None:
                return line
            node = nxt
        elif isinstance(node, yaml.SequenceNode) and isinstance(part, int) and 0 <= part < len(node.value):
            node = node.value[part]
            line = node.start_mark.line + 1
        else:
            return line
    if node is not None and not isinstance(node, (yaml.MappingNode, yaml.SequenceNode)):
        line = node.start_mark.line + 1
    return line


def field_name(loc: Sequence[str | int]) -> str:
    """``('methods', 0, 'grid', 'k_max', 1)`` -> ``methods[0].grid.k_max[1]``."""
    out = ""
    for part in loc:
        if isinstance(part, int):
            out += f"[{part}]"
        else:
            out += ("." if out else "") + str(part)
    return out or "<document>"


def read_yaml(path: str | Path) -> tuple[dict, yaml.Node | None]:
    """(data, root node) of a YAML mapping file; InputError/ConfigError on unreadable input."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: config file not found")
    data, node = parse_yaml(path)
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}:1: the config must be a mapping of fields, got {type(data).__name__}")
    return data, node


def validation_message(exc: ValidationError, path, root: yaml.Node | None) -> str:
    """The first pydantic error as ``FILE:LINE: field a.b: message``.

    A union (a file name or a generator) fails in each member: the error of the member that was
    meant is named (not the plain-string one), without pydantic's member tags in the field."""
    errors = exc.errors()
    err = max(errors, key=lambda e: ("str" not in e["loc"], len(e["loc"])))
    loc = tuple(str(x) if not isinstance(x, int) else x for x in err["loc"] if not _UNION_TAG.match(str(x)))
    field = ".".join(str(x) for x in loc) or "(top)"
    where = f"{path}:{line_of(root, loc)}" if root is not None else str(path)
    more = f" (and {len(exc.errors()) - 1} more)" if len(exc.errors()) > 1 else ""
    return f"{where}: field {field}: {err['msg']}{more}"


def load_config(path: str | Path, model: type[M], overrides: dict | None = None, strict: bool = False) -> M:
    """Parse and validate a YAML config file; CLI ``overrides`` are applied on top. ``strict``:
    no coercion (``true`` is not 1, ``"2"`` is not 2), as the sweep configs."""
    data, root = read_yaml(path)
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    try:
        return model.model_validate(data, strict=strict)
    except ValidationError as exc:
        raise ConfigError(validation_message(exc, path, root)) from None
