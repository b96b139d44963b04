"""Command groups of the CLI (each module has ``attach(app)`` or an ``app``) and their shared entry."""

from __future__ import annotations

import sys


_COMMANDS: dict = {}


def one_line(text: str) -> str:
    """A message on one line: its lines joined with '; '."""
    return "; ".join(part.strip() for part in str(text).splitlines() if part.strip())


def run_app(app, argv: list[str] | None, prog_name: str) -> None:
    """Run a typer app. An input error (BsiIcpError) and a command-line usage error (unknown
    option, a value of the wrong type) print one line ``error: …`` and exit with code 2."""
    import typer

    from ..errors import BsiIcpError

    # building the click command is not free and main() may run many times (tests, fuzzing); the
    # key changes when a command or a group (the rotations stub or the real one) is swapped
    key = (id(app), tuple(id(c.callback) for c in app.registered_commands),
           tuple((g.name, id(g.typer_instance)) for g in app.registered_groups))
    command = _COMMANDS.get(key)
    if command is None:
        command = _COMMANDS[key] = typer.main.get_command(app)
    try:
        code = command.main(args=argv, prog_name=prog_name, standalone_mode=False)
    except BsiIcpError as exc:
        typer.echo(f"error: {one_line(exc)}", err=True)
        sys.exit(exc.exit_code)
    except typer.Abort:
        typer.echo("error: aborted", err=True)
        sys.exit(130)
    except typer.TyperException as exc:   # click's usage errors
        message = one_line(exc.format_message()) if hasattr(exc, "format_message") else one_line(exc)
        if message:   # no arguments: the help was printed
            typer.echo(f"error: {message} (see {prog_name} --help)", err=True)
        sys.exit(getattr(exc, "exit_code", 2))
    sys.exit(code if isinstance(code, int) else 0)   # as click's standalone mode
