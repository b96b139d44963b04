"""``bsi-icp register SOURCE TARGET`` and ``bsi-icp demo``."""

from __future__ import annotations

from pathlib import Path
from typing import Optional

import typer


def register_cmd(
    source: Path = typer.Argument(..., help="source surface (PLY, OBJ, OFF, STL, VTK/VTU)"),
    target: Path = typer.Argument(..., help="target surface or point cloud (also XYZ)"),
    out: Path = typer.Option(Path("out/register"), "-o", "--out", help="output folder"),
    method: Optional[str] = typer.Option(None, help="bsi (default) or baseline"),
    config: Optional[Path] = typer.Option(None, "--config", help="YAML with RegistrationConfig fields"),
    align: Optional[str] = typer.Option(None, help="none | similarity | global"),
    cage: Optional[str] = typer.Option(None, help="auto (default: solid if SOURCE is closed but for small holes, else enclosing) | solid | enclosing | interior"),
    cage_tets: Optional[int] = typer.Option(None, help="target number of cage tets"),
    cage_file: Optional[Path] = typer.Option(None, "--cage-file",
                                             help="reuse a cage (tet mesh in the source's frame, e.g. an earlier run's cage_source.vtu)"),
    k_max: Optional[float] = typer.Option(None, "--k-max", help="final bound on scaled isometric distortion"),
    iterations: Optional[int] = typer.Option(None, help="ICP iterations (at most), with a landmark file or automatic landmarks alike"),
    solver: Optional[str] = typer.Option(None, help="active (default) | ipm | clarabel | admm | cvxpy[:SOLVER]"),
    landmarks: Optional[Path] = typer.Option(None, help="landmark pairs file: 'source_vertex target_vertex' per line"),
    auto_correspondences: Optional[bool] = typer.Option(
        None, "--auto-correspondences/--no-auto-correspondences",
        help="without --landmarks: matches of an intrinsic functional map guide the first iterations "
             "(default: the config's)"),
    ground_truth: Optional[str] = typer.Option(None, "--ground-truth", help="same-connectivity or a surface file"),
    seed: Optional[int] = typer.Option(None, help="random seed"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bar and no first-run compile notice"),
    overwrite: bool = typer.Option(False, "--overwrite", help="replace a non-empty output folder (whole, never mixed)"),
):
    """Register SOURCE onto TARGET; writes the deformed source, the cage, metrics and history,
    then prints what the written files certify (exit code 3 when no certified map was reached)."""
    from ..atomic import output_folder
    from ..config_io import load_config
    from ..errors import UncertifiedError
    from ..registration.api import register
    from ..registration.guarantee import certify_saved, enforced
    from ..registration.config import RegistrationConfig

    overrides = {"method": method, "align": align, "cage": cage, "cage_tets": cage_tets, "k_max": k_max,
                 "cage_file": str(cage_file) if cage_file else None,
                 "iterations": iterations, "auto_iterations": iterations, "solver": solver, "seed": seed,
                 "landmarks": str(landmarks) if landmarks else None, "auto_correspondences": auto_correspondences}
    if config is not None:
        cfg = load_config(config, RegistrationConfig, overrides, strict=True)
    else:  # validated by register(): a bad option value is a ConfigError (one line, exit 2)
        cfg = {k: v for k, v in overrides.items() if v is not None}
    # before the work: a folder that cannot be written would lose the result; all files are
    # written into a staging folder that replaces -o only once complete
    with output_folder(out, overwrite) as tmp:
        if not quiet:
            _announce_compiling()
        # Ctrl-C keeps the last completed ICP iteration: it is written, then the exit code is 130
        res = register(source, target, cfg, ground_truth=ground_truth, progress=not quiet, keep_on_interrupt=True)
        res.save(tmp)
    for role, done in res.repairs.items():
        if done:
            typer.echo(f"{role} repaired for the computation (the output keeps the file's mesh): {'; '.join(done)}")
    hyp = res.metrics.get("alignment_hypotheses")
    if hyp and hyp["ambiguous"]:
        typer.echo(f"warning: two alignment hypotheses {hyp['runner_up_angle']:.0f}° apart scored within "
                   f"{100 * hyp['margin']:.0f} % of each other (chose {hyp['chosen']}; metrics.json "
                   f"alignment_hypotheses); check the result, or give --landmarks", err=True)
    cert = certify_saved(res, out)   # recomputed from the files written
    typer.echo(res.summary())
    typer.echo(f"outputs in {out}")
    typer.echo(cert.line())
    if enforced(cert) and not cert.certified:
        raise UncertifiedError(f"no certified map ({cert.reason}); the outputs in {out} are written with "
                               f"certified: false")
    stopped = res.metrics.get("interrupted_at")
    if stopped is not None:
        auto = bool((res.metrics.get("auto_correspondences") or {}).get("landmarks"))
        of = RegistrationConfig(**res.config).loop_iterations(auto)
        failure = res.metrics.get("solver_failure")
        if failure:   # the last completed iteration is written; the run did not finish
            typer.echo(f"error: the step solver failed in ICP iteration {stopped + 1} ({failure}); the outputs are "
                       f"those of iteration {stopped} of {of}", err=True)
            raise typer.Exit(1)
        typer.echo(f"interrupted during ICP iteration {stopped + 1}: the outputs are those of iteration {stopped} "
                   f"of {of}", err=True)
        raise typer.Exit(130)


def _announce_compiling() -> None:
    """Say so before numba compiles a kernel whose cache is missing or stale (a first run)."""
    from ..jit_cache import announce_compiling

    announce_compiling(lambda msg: typer.echo(msg, err=True))


def demo_cmd(out: Path = typer.Option(Path("out/demo"), "-o", "--out", help="output folder"),
             seed: int = typer.Option(0, min=0, max=2**32 - 1, help="random seed of the generated pair"),
             solver: Optional[str] = typer.Option(None, help="backend for bsi-ICP"),
             quiet: bool = typer.Option(False, "-q", "--quiet"),
             overwrite: bool = typer.Option(False, "--overwrite", help="replace a non-empty output folder (whole)")):
    """Generate a pair (a limb and a copy bent at a joint and stretched), register it with both
    methods, print the comparison recomputed from the written files and write index.html and
    comparison.png."""
    from ..atomic import output_folder
    from ..registration.demo import run_demo
    from ..report.demo_page import write_demo_page

    with output_folder(out, overwrite) as tmp:
        if not quiet:
            _announce_compiling()
        run_demo(tmp, seed=seed, solver=solver, progress=not quiet, echo=typer.echo, shown=out)
        write_demo_page(tmp)
    typer.echo(f"results in {out}; the page: {out / 'index.html'}")


def attach(app: typer.Typer) -> None:
    app.command("register")(register_cmd)
    app.command("demo")(demo_cmd)
