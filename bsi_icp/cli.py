"""Command line: ``bsi-icp register | deform | demo | sweep | results | report | rotations``.

Errors caused by input print one line ``error: …`` and exit with code 2; internal errors exit 1.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path
from typing import Optional

import typer


app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="Non-rigid registration with bounded isometric distortion and no flipped tets.")


@app.command()
def deform(config: Path = typer.Argument(..., help="deformation config (YAML)"),
           out: Path = typer.Option(Path("out/deform"), "-o", "--out", help="output folder"),
           solver: Optional[str] = typer.Option(None, help="backend: admm, clarabel, cvxpy[:SOLVER]"),
           quiet: bool = typer.Option(False, "-q", "--quiet")):
    """Handle-based volumetric deformation of a tet mesh (paper Figures 1, 2)."""
    from .atomic import output_dir
    from .config_io import load_config
    from .deform import DeformConfig, deform as run, write_outputs

    cfg = load_config(config, DeformConfig, {"solver": solver})
    output_dir(out)

    def progress(entry):
        if quiet:
            return
        if "outer" in entry:
            typer.echo(f"  eqc k={entry['k']:.5g} tau={entry['tau']:.3g} measured={entry['measured']:.5g} "
                       f"rounds={entry['rounds']}")
        else:
            typer.echo(f"  round {entry['round']:2d} objective={entry['objective']:.8g} "
                       f"max|dA|={entry['max_change']:.3g} {entry['seconds']:.2f}s")

    # Ctrl-C keeps the map reached so far: it is written, then the exit code is 130
    result = run(cfg, base=config.parent, progress=progress, keep_on_interrupt=True)
    write_outputs(out, result, cfg)
    m = result["metrics"]
    typer.echo(f"{cfg.energy}/{m['space']} k={cfg.k:g}: conformal max {m['conformal_max']:.4g}, "
               f"isometric max {m['isometric_max']:.4g}, sigma in [{m['sigma_min']:.4g}, {m['sigma_max']:.4g}], "
               f"flipped {m['flipped']}, {m['rounds']} rounds, {m['seconds']:.1f}s -> {out}")
    if m.get("interrupted"):
        what = "outer iterations" if cfg.energy == "eqc" else "rounds"
        typer.echo(f"interrupted: the outputs are the map after {m['rounds']} completed {what}", err=True)
        raise typer.Exit(130)


def _optional(module: str):
    """Import a command module if it is part of this installation (None otherwise)."""
    if importlib.util.find_spec(module) is None:
        return None
    return importlib.import_module(module)


_ROTATIONS_HELP = "SO(3) geodesics and weighted Karcher means (paper 6.3)."


def _register_commands(argv: list[str] | None = None):
    for name in ("bsi_icp.commands.register", "bsi_icp.commands.sweep"):
        mod = _optional(name)
        if mod is not None and hasattr(mod, "attach"):
            mod.attach(app)
    args = sys.argv[1:] if argv is None else argv
    app.registered_groups = [g for g in app.registered_groups if g.name != "rotations"]  # main() runs again in tests
    if next((a for a in args if not a.startswith("-")), None) != "rotations":
        # listed by --help without importing it (numpy, scipy and numba: most of the start-up)
        if importlib.util.find_spec("bsi_icp.commands.rotations") is not None:
            app.add_typer(typer.Typer(), name="rotations", help=_ROTATIONS_HELP)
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
