"""Atomic file writes: write to a temporary file in the same folder, then rename over the target.

A crash leaves either the old file or the new one, never a half-written file. The commands check
their output folder (:func:`output_dir`) or file (:func:`output_file`) before they start, so that
a folder that cannot be written is reported at once, not after a registration's work is done;
a folder that fails later (a full disk) is an :class:`~bsi_icp.errors.OutputError` too.
"""

from __future__ import annotations

import errno
import json
import os
import tempfile
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import numpy as np
import yaml

from .errors import OutputError

# errors raised while a file is written that come from where it is written, not from the
# program: reported as one line (exit code 2)
_FS_ERRORS = {errno.EACCES, errno.EPERM, errno.EROFS, errno.ENOSPC, errno.EDQUOT}


def _output_error(path, exc: OSError, option: str) -> OutputError:
    why = exc.strerror or str(exc)
    where = f" ({exc.filename})" if exc.filename and str(exc.filename) != str(path) else ""
    return OutputError(f"{path}: cannot write here: {why}{where}; choose another {option}")


def _writable_dir(folder: Path, shown: Path, option: str) -> None:
    for up in (folder, *folder.parents):   # the nearest existing ancestor must be a folder
        if up.exists():
            if not up.is_dir():
                raise OutputError(f"{shown}: cannot write here: {up} is a file, not a folder; "
                                  f"choose another {option}")
            break
    try:
        folder.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test.", dir=folder)
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise _output_error(shown, exc, option) from None


def output_dir(path: str | os.PathLike, option: str = "-o/--out") -> Path:
    """Create the folder ``path`` (and its parents) and check that a file can be written in it;
    an :class:`OutputError` naming ``option`` otherwise."""
    path = Path(path)
    _writable_dir(path, path, option)
    return path


def output_file(path: str | os.PathLike, option: str = "-o/--out") -> Path:
    """Check that the file ``path`` can be written: not a folder, its folder as :func:`output_dir`."""
    path = Path(path)
    if path.is_dir():
        raise OutputError(f"{path}: is a folder, expected a file name; choose another {option}")
    _writable_dir(path.parent, path, option)
    return path


@contextmanager
def atomic_path(path: str | os.PathLike, suffix: str | None = None):
    """Yield a temporary path next to ``path``; rename it onto ``path`` if the block succeeds.
    A file-system error (no such folder, permission, full disk) is an :class:`OutputError`."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or path.suffix, dir=path.parent)
        os.close(fd)
    except OSError as exc:
        raise _output_error(path, exc, "output folder") from None
    try:
        yield Path(tmp)
        os.replace(tmp, path)
    except BaseException as exc:
        Path(tmp).unlink(missing_ok=True)
        if isinstance(exc, OSError) and exc.errno in _FS_ERRORS:
            raise _output_error(path, exc, "output folder") from None
        raise


def atomic_write(path: str | os.PathLike, write: Callable[[Path], object]) -> Path:
    """Call ``write(tmp)`` for a temporary file next to ``path``, then rename it onto ``path``
    (:func:`atomic_path`); returns ``path``."""
    with atomic_path(path) as tmp:
        write(tmp)
    return Path(path)


def _plain(o):
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if isinstance(o, np.ndarray):
        return _plain(o.tolist())
    if isinstance(o, (np.floating,)):
        return float(o)
    if isinstance(o, (np.integer,)):
        return int(o)
    if isinstance(o, (np.bool_,)):
        return bool(o)
    if isinstance(o, Path):
        return str(o)
    if isinstance(o, float) and not np.isfinite(o):
        return None if np.isnan(o) else ("inf" if o > 0 else "-inf")
    return o


def write_json(path, data) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(json.dumps(_plain(data), indent=2, allow_nan=False) + "\n")


def write_yaml(path, data) -> None:
    with atomic_path(path) as tmp:
        tmp.write_text(yaml.safe_dump(_plain(data), sort_keys=False))
