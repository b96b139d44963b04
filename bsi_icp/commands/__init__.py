"""Command groups of the CLI (each module has ``attach(app)`` or an ``app``) and their shared entry."""

from __future__ import annotations

import sys


def run_app(app, argv: list[str] | None, prog_name: str) -> None:
    """Run a typer app; an input error (BsiIcpError) prints one line and exits with its code (2)."""
    import typer

    from ..errors import BsiIcpError

    try:
        app(args=argv, prog_name=prog_name)
    except BsiIcpError as exc:
        typer.echo(f"error: {exc}", err=True)
        sys.exit(exc.exit_code)
