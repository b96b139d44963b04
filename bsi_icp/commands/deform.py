"""``bsi-icp deform CONFIG``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def deform_cmd(config: Path = typer.Argument(..., help="deformation config (YAML)"),
           out: Path = typer.Option(Path("out/deform"), "-o", "--out", help="output folder"),
           solver: Optional[str] = typer.Option(None, help="backend: admm, clarabel, cvxpy[:SOLVER]"),
           quiet: bool = typer.Option(False, "-q", "--quiet"),
           overwrite: bool = typer.Option(False, "--overwrite", help="replace a non-empty output folder (whole)")):
    """Handle-based volumetric deformation of a tet mesh (paper Figures 1, 2); prints what the
    written files certify (exit code 3 when the claimed bound does not hold)."""
    from ..atomic import output_folder
    from ..config_io import load_config
    from ..deform import DeformConfig, certify_written, deform as run, write_outputs
    from ..errors import UncertifiedError

    cfg = load_config(config, DeformConfig, {"solver": solver})
    stage = output_folder(out, overwrite)   # checked before the work; replaced whole once complete
    if not quiet:
        from ..jit_cache import announce_compiling

        announce_compiling(lambda msg: typer.echo(msg, err=True))   # before numba compiles a kernel (a first run)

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
    with stage as tmp:
        result = run(cfg, base=config.parent, progress=progress, keep_on_interrupt=True)
        write_outputs(tmp, result, cfg)
    m = result["metrics"]
    typer.echo(f"{cfg.energy}/{m['space']} k={cfg.k:g}: conformal max {m['conformal_max']:.4g}, "
               f"isometric max {m['isometric_max']:.4g}, sigma in [{m['sigma_min']:.4g}, {m['sigma_max']:.4g}], "
               f"flipped {m['flipped']}, {m['rounds']} rounds, {m['seconds']:.1f}s -> {out}")
    cert = certify_written(out, result)   # recomputed from the files just written
    typer.echo(cert.line())
    if cert.bound != "none" and not cert.certified:
        raise UncertifiedError(f"no certified map ({cert.reason}); the outputs in {out} are written with "
                               f"certified: false")
    if m.get("interrupted"):
        what = "outer iterations" if cfg.energy == "eqc" else "rounds"
        typer.echo(f"interrupted: the outputs are the map after {m['rounds']} completed {what}", err=True)
        raise typer.Exit(130)


def attach(app: typer.Typer) -> None:
    app.command("deform")(deform_cmd)
