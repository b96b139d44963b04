"""``bsi-icp rotations mean FILE``, ``grid -o out.png`` (Fig. 11) and ``figures`` (docs/rotations.md), paper §6.3.

The file formats are those of :mod:`bsi_icp.rotation_files` (docs/rotations.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import numpy as np
import typer

from ..atomic import output_file, staged_files
from ..errors import InputError
from ..rotation_files import format_rotation, read_rotations

app = typer.Typer(add_completion=False, no_args_is_help=True,
                  help="SO(3) geodesics and weighted Karcher means by Algorithm 2 (paper 6.3).")


@app.command()
def mean(file: Path = typer.Argument(..., help="rotations as CSV or JSON (see docs/rotations.md)"),
         segments: int = typer.Option(8, "-n", "--segments", min=1, max=1000, help="segments per discrete geodesic"),
         fmt: Optional[str] = typer.Option(None, "--format",
                                           help="quaternion | matrix | axis-angle (headerless CSV)"),
         solver: str = typer.Option("clarabel", help="step backend: clarabel, admm, cvxpy[:SOLVER]"),
         verbose: bool = typer.Option(False, "-v", "--verbose", help="diagnostics on stderr")):
    """Print the approximate weighted Karcher mean of the rotations in FILE (eq. 22)."""
    from ..rotations import antipodal_pair, karcher_mean

    data = read_rotations(file, fmt)
    keep = np.flatnonzero(data.weights > 0) if data.weights is not None else np.arange(len(data.R))
    pair = antipodal_pair(data.R[keep]) if len(keep) > 1 else None
    if pair is not None:
        a, b = (data.lines[keep[p]] for p in pair)
        raise InputError(f"{file}:{b}: this rotation and the one on line {a} are antipodal (dist ≈ π); "
                         "their mean is not unique: keep the rotations within a ball of diameter < π")
    res = karcher_mean(data.R, data.weights, segments, solver=solver)
    typer.echo(format_rotation(res.mean, data.fmt, data.kind))
    if verbose:
        typer.echo(f"k={len(res.kept)} n={segments} energy={res.energy:.8g} so3_error={res.so3_error:.3g} "
                   f"radius={res.radius:.6g} unique={res.unique} rounds={res.rounds}", err=True)


@app.command()
def grid(out: Path = typer.Option(Path("rotations_grid.png"), "-o", "--out", help="output image (PNG)"),
         size: int = typer.Option(5, min=1, max=64, help="grid cells per side"),
         segments: int = typer.Option(6, "-n", "--segments", min=1, max=1000, help="segments per discrete geodesic"),
         corners: Optional[Path] = typer.Option(None, help="file with 4 rotations: top-left, top-right, "
                                                "bottom-left, bottom-right (default: built in)"),
         solver: str = typer.Option("clarabel", help="step backend")):
    """Draw Figure 11: weighted Karcher means of 4 corner rotations next to Alexa's log-linear blend."""
    if size < 2:
        raise InputError(f"--size {size}: need at least 2 cells per side")
    from ..report.rotation_figures import draw_grid
    from ..rotations import border_errors, default_corners, grid_means

    C = default_corners() if corners is None else read_rotations(corners).R
    if len(C) != 4:
        raise InputError(f"{corners}: {len(C)} rotations, need exactly 4 corners")
    output_file(out)
    ours, alexa = grid_means(C, size, segments, solver)
    err = border_errors(C, ours, alexa)
    draw_grid(out, ours, alexa, err, segments)
    typer.echo(f"wrote {out}")
    typer.echo("max angle (rad) to the border geodesic: at the SLERP parameter | off the curve")
    typer.echo("border     ours      alexa   |    ours      alexa")
    for name, (o, a, oo, ao) in err.items():
        typer.echo(f"{name:7s} {o:9.3g} {a:9.3g}   | {oo:9.3g} {ao:9.3g}")


@app.command()
def figures(out: Path = typer.Option(Path("docs/img"), "-o", "--out", help="folder for the PNGs"),
            seed: int = typer.Option(0, min=0, max=2**32 - 1), solver: str = typer.Option("clarabel")):
    """Regenerate docs/img/rotations_*.png and print the tables of docs/rotations.md."""
    from ..report.rotation_figures import write_docs_figures

    with staged_files(out) as stage:   # the three PNGs appear together, after all the work
        write_docs_figures(stage, seed=seed, solver=solver, echo=typer.echo)
    typer.echo(f"\nwrote {out}/rotations_grid.png, rotations_karcher.png, rotations_convergence.png")


def main(argv: list[str] | None = None) -> None:
    """Standalone entry (``python -m bsi_icp.commands.rotations``)."""
    from bsi_icp.commands import run_app

    run_app(app, argv, "bsi-icp rotations")


if __name__ == "__main__":
    main()
