"""Command line: ``bsi-icp register | apply | deform | demo | sweep | results | report | rotations``.

Errors caused by input print one line ``error: …`` and exit with code 2; internal errors exit 1.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys

import typer


app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Non-rigid registration with bounded isometric distortion and no flipped tets.")


def _optional(module: str):
    """Import a command module if it is part of this installation (None otherwise)."""
    if importlib.util.find_spec(module) is None:
        return None
    return importlib.import_module(module)


_ROTATIONS_HELP = "SO(3) geodesics and weighted Karcher means (paper 6.3)."


_ROTATIONS_STUB = typer.Typer()   # one instance, so that the built command can be reused
_ATTACHED: list = []


def _register_commands(argv: list[str] | None = None):
    if not _ATTACHED:   # once: main() may run many times in one process (tests, fuzzing)
        _ATTACHED.append(True)
        for name in ("bsi_icp.commands.deform", "bsi_icp.commands.register", "bsi_icp.commands.apply",
                     "bsi_icp.commands.sweep"):
            mod = _optional(name)
            if mod is not None and hasattr(mod, "attach"):
                mod.attach(app)
    args = sys.argv[1:] if argv is None else argv
    app.registered_groups = [g for g in app.registered_groups if g.name != "rotations"]  # main() runs again in tests
    if next((a for a in args if not a.startswith("-")), None) != "rotations":
        # listed by --help without importing it (numpy, scipy and numba: most of the start-up)
        if importlib.util.find_spec("bsi_icp.commands.rotations") is not None:
            app.add_typer(_ROTATIONS_STUB, name="rotations", help=_ROTATIONS_HELP)
        return
    rot = _optional("bsi_icp.commands.rotations")
    if rot is not None and hasattr(rot, "app"):
        app.add_typer(rot.app, name="rotations", help=_ROTATIONS_HELP)


@app.callback()
def _root():
    """Non-rigid registration with bounded isometric distortion and no flipped tets."""


def main(argv: list[str] | None = None) -> None:
    from .commands import run_app

    _register_commands(argv)
    run_app(app, argv, "bsi-icp")


if __name__ == "__main__":
    main()
