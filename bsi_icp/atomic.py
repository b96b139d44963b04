"""Atomic file writes: write to a temporary file in the same folder, then rename over the target.

A crash leaves either the old file or the new one, never a half-written file. The commands check
their output folder (:func:`output_dir`) or file (:func:`output_file`) before they start, so that
a folder that cannot be written is reported at once, not after a registration's work is done;
a folder that fails later (a full disk) is an :class:`~bsi_icp.errors.OutputError` too.

Output folders are all or nothing (:func:`output_folder`): a command writes into a hidden
staging folder beside ``-o`` and renames it into place once every file is written; an existing
non-empty folder is refused unless ``overwrite``, and then swapped out whole in one rename
(Linux ``renameat2(RENAME_EXCHANGE)``), so a crash, a full disk or a kill at any moment leaves
either the old folder or the complete new one. Files and folders get the modes the umask
gives (``tempfile`` alone would make them 0600 and 0700).
"""

from __future__ import annotations

import ctypes
import errno
import json
import os
import shutil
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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def usual_mode(path: str | os.PathLike, folder: bool = False) -> None:
    """Give ``path`` the mode a plain ``open``/``mkdir`` would: 0666 (0777) less the umask."""
    os.chmod(path, (0o777 if folder else 0o666) & ~_umask())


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
        usual_mode(tmp)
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


# ------------------------------------------------------------------------- output folders
_STAGE = ".{name}.partial-{pid}-"


def _exchange(a: Path, b: Path) -> bool:
    """Swap the folders ``a`` and ``b`` in one step (Linux renameat2 RENAME_EXCHANGE); False
    where the system or file system cannot."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        fn = libc.renameat2
    except (OSError, AttributeError):
        return False
    AT_FDCWD, RENAME_EXCHANGE = -100, 2
    if fn(AT_FDCWD, os.fsencode(a), AT_FDCWD, os.fsencode(b), RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.ENOSYS, errno.EINVAL, errno.ENOTSUP):
        return False
    raise OSError(err, os.strerror(err), str(b))


def _clean_stale(parent: Path, name: str) -> None:
    """Remove staging folders of ``name`` left by processes that no longer run (killed)."""
    prefix = f".{name}.partial-"
    try:
        entries = list(parent.iterdir())
    except OSError:
        return
    for p in entries:
        if not p.name.startswith(prefix) or not p.is_dir():
            continue
        pid = p.name[len(prefix):].split("-", 1)[0]
        if not pid.isdigit():
            continue
        try:
            os.kill(int(pid), 0)
        except ProcessLookupError:
            shutil.rmtree(p, ignore_errors=True)
        except OSError:
            pass


class OutputFolder:
    """A staged output folder: files go to :attr:`path` (hidden, beside the target); on a
    clean exit of the ``with`` block it is renamed onto :attr:`target`, on an error removed."""

    def __init__(self, target: Path, stage: Path):
        self.target, self.path = target, stage

    def __enter__(self) -> Path:
        return self.path

    def commit(self) -> Path:
        """Rename the staging folder onto the target: in one step where it exists (the old
        folder is then removed), else a plain rename."""
        t = self.target
        try:
            if t.is_dir() and any(t.iterdir()):
                if not _exchange(self.path, t):
                    old = t.with_name(f".{t.name}.old-{os.getpid()}")
                    os.rename(t, old)
                    os.rename(self.path, t)
                    self.path = old
                shutil.rmtree(self.path, ignore_errors=True)   # now the old content
            else:
                if t.is_dir():
                    t.rmdir()
                os.rename(self.path, t)
        except OSError as exc:
            raise _output_error(t, exc, "-o/--out") from None
        return t

    def discard(self) -> None:
        shutil.rmtree(self.path, ignore_errors=True)

    def __exit__(self, typ, exc, tb):
        if typ is None:
            self.commit()
        else:
            self.discard()
        return False


def output_folder(path: str | os.PathLike, overwrite: bool = False, option: str = "-o/--out") -> OutputFolder:
    """Check ``path`` as an output folder and open its staging folder (before the work).

    Refused (:class:`OutputError`, one line): an empty name or the current folder or one of
    its parents, a file, a non-empty folder without ``overwrite``, a place that cannot be
    written. Use as ``with output_folder(out, overwrite) as tmp: write files into tmp``.
    """
    raw = os.fspath(path)
    if raw.strip() in ("", "."):
        raise OutputError(f"{option} is '{raw}', the current folder; name a new or empty folder")
    target = Path(raw).expanduser()
    full = target.resolve()
    if full == Path.cwd().resolve() or full in Path.cwd().resolve().parents:
        raise OutputError(f"{target}: is the current folder or holds it; name a new or empty folder as {option}")
    if target.exists() and not target.is_dir():
        raise OutputError(f"{target}: is a file, not a folder; choose another {option}")
    if target.is_dir() and any(target.iterdir()) and not overwrite:
        raise OutputError(f"{target}: the folder exists and is not empty; pass --overwrite to replace it "
                          f"whole, or choose another {option}")
    parent = target.parent
    _writable_dir(parent, target, option)
    _clean_stale(parent, target.name)
    try:
        stage = Path(tempfile.mkdtemp(prefix=_STAGE.format(name=target.name, pid=os.getpid()), dir=parent))
        usual_mode(stage, folder=True)
    except OSError as exc:
        raise _output_error(target, exc, option) from None
    return OutputFolder(target, stage)


@contextmanager
def staged_files(folder: str | os.PathLike, option: str = "-o/--out"):
    """Yield a hidden staging folder inside ``folder``; once the block succeeds, move each file
    written there into ``folder`` (one rename each, after all the work), else remove it.

    For outputs that share a folder with other files (figures into docs/img): a failure or a
    kill during the work leaves ``folder`` as it was; no file is ever half written.
    """
    folder = output_dir(folder, option)
    try:
        stage = Path(tempfile.mkdtemp(prefix=".staged-", dir=folder))
    except OSError as exc:
        raise _output_error(folder, exc, option) from None
    try:
        yield stage
        for p in sorted(stage.iterdir()):
            usual_mode(p)
            os.replace(p, folder / p.name)
    except OSError as exc:
        if exc.errno in _FS_ERRORS:
            raise _output_error(folder, exc, option) from None
        raise
    finally:
        shutil.rmtree(stage, ignore_errors=True)
