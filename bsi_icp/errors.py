"""Errors a user can cause. The CLI prints them as one line and exits with code 2 (an
uncertified result, UncertifiedError, with code 3)."""


def read_text(path, what: str = "file") -> str:
    """The text of ``path`` (UTF-8); an :class:`InputError` naming the file when it is missing,
    unreadable or not text (binary data)."""
    from pathlib import Path

    path = Path(path)
    try:
        data = path.read_bytes()
    except FileNotFoundError:
        raise InputError(f"{path}: {what} not found") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read the {what} ({exc.strerror})") from None
    try:
        text = data.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: the {what} is not text (byte {exc.start} is not UTF-8); give a text file") from None
    if "\x00" in text:
        raise InputError(f"{path}: the {what} is not text (it holds NUL bytes); give a text file")
    return text


class BsiIcpError(Exception):
    """Base of every error caused by input (files, configs, parameters)."""

    exit_code = 2


class InputError(BsiIcpError):
    """A file or an in-memory input is missing, unreadable or malformed."""


class ConfigError(BsiIcpError):
    """A configuration field has a wrong name, type or value."""


class OutputError(BsiIcpError):
    """An output folder or file cannot be created or written (checked before the work starts)."""


class MeshError(BsiIcpError):
    """A mesh is empty, degenerate, of the wrong kind or inconsistent."""


class SolverError(BsiIcpError):
    """A solver did not report a solved problem (status named in the message)."""


class InfeasibleError(SolverError):
    """The requested bounds cannot be met from the current state."""


class UncertifiedError(BsiIcpError):
    """A run ended without a certified map: its outputs are written with ``certified: false``
    and the command exits with code 3."""

    exit_code = 3
