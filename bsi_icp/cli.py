"""Command line: ``bsi-icp register | apply | deform | demo | sweep | results | report | rotations``.

Errors caused by input print one line ``error: …`` and exit with code 2; internal errors exit 1.
"""

from __future__ import annotations

import importlib
import importlib.util

import typer


app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Non-rigid registration with bounded isometric distortion and no flipped tets.")


def _optional(module: str):
    """Import a command module if it is part of this installation (None otherwise)."""
    if importlib.util.find_spec(module) is None:
        return None
    return importlib.import_module(module)


def _register_commands():
    for name in ("bsi_icp.commands.deform", "bsi_icp.commands.register", "bsi_icp.commands.apply",
                 "bsi_icp.commands.sweep"):
        mod = _optional(name)
        if mod is not None and hasattr(mod, "attach"):
            mod.attach(app)
    rot = _optional("bsi_icp.commands.rotations")
    if rot is not None and hasattr(rot, "app"):
        app.add_typer(rot.app, name="rotations", help="SO(3) geodesics and weighted Karcher means (paper 6.3).")


@app.callback()
def _root():
    """Non-rigid registration with bounded isometric distortion and no flipped tets."""


def main(argv: list[str] | None = None) -> None:
    from .commands import run_app

    _register_commands()
    run_app(app, argv, "bsi-icp")


if __name__ == "__main__":
    main()
