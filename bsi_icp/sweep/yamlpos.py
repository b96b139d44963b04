"""YAML loading that remembers where every value came from, so config errors can name
``file:line:field``.

The document is composed into PyYAML's node tree (which carries start marks) and then
constructed into plain Python data; :func:`line_of` walks the node tree along a pydantic
error location (keys and list indices) and returns the 1-based line of the deepest node it
reaches.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Sequence

import yaml

from bsi_icp.errors import ConfigError


def load(path: str | Path) -> tuple[Any, yaml.Node | None]:
    """Parse ``path``: ``(data, root node)``. Unreadable files and syntax errors raise ConfigError."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as e:
        raise ConfigError(f"{path}: cannot read the sweep config ({e.strerror}); check the path") from None
    loader = yaml.SafeLoader(text)
    try:
        node = loader.get_single_node()
        data = loader.construct_document(node) if node is not None else None
    except yaml.MarkedYAMLError as e:
        mark = e.problem_mark or e.context_mark
        line = mark.line + 1 if mark is not None else 1
        raise ConfigError(f"{path}:{line}: invalid YAML: {e.problem or e}") from None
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
