"""``bsi-icp sweep CONFIG``, ``bsi-icp results DB``, ``bsi-icp report DB``.

``attach(app)`` adds the three commands to the main typer app; ``python -m
bsi_icp.commands.sweep sweep|results|report ...`` runs them standalone, with the same error
handling as the CLI (a BsiIcpError prints one line and exits with code 2).
"""

from __future__ import annotations

from pathlib import Path
from typing import List, Optional

import typer


def sweep_cmd(
    config: Path = typer.Argument(..., help="sweep config (YAML), e.g. configs/sweeps/teeth.yaml"),
    workers: int = typer.Option(1, "--workers", "-j", help="runs at once in the local pool"),
    scheduler: Optional[str] = typer.Option(None, "--scheduler", help="Dask scheduler address, tcp://HOST:PORT"),
    cluster: Optional[str] = typer.Option(None, "--cluster", help="start a Dask LocalCluster: local:N"),
    output: Optional[Path] = typer.Option(None, "--output", "-o", help="output folder (overrides the config's)"),
    retry_failed: bool = typer.Option(False, "--retry-failed", help="run again the runs recorded as error/timeout"),
    dry_run: bool = typer.Option(False, "--dry-run", help="validate and list the runs, run nothing"),
    quiet: bool = typer.Option(False, "-q", "--quiet", help="no progress bar"),
):
    """Run every (pair, method, parameters) of CONFIG once; results go to OUTPUT/sweep.sqlite."""
    from bsi_icp.sweep import config as cfgmod
    from bsi_icp.sweep.plan import plan
    from bsi_icp.sweep.runner import run_sweep

    if scheduler and cluster:
        from bsi_icp.errors import ConfigError

        raise ConfigError("--scheduler and --cluster: give one of them")
    cfg = cfgmod.load(config)
    if dry_run:
        runs = plan(cfg)
        for r in runs:
            typer.echo(f"{r.pair:24s} {r.method:14s} {r.params}")
        typer.echo(f"{len(runs)} runs -> {output or cfg.output_dir}")
        return
    c = run_sweep(cfg, workers=workers, scheduler=scheduler, cluster=cluster, retry_failed=retry_failed,
                  progress=not quiet, output=output)
    out = output or cfg.output_dir
    typer.echo(f"sweep {cfg.name}: {c['total']} runs, {c['skipped']} already done, {c['ok']} ok, "
               f"{c['error']} failed, {c['timeout']} timed out"
               + (f", {c['recovered']} recovered after an interruption" if c.get("recovered") else "")
               + f" -> {out / 'sweep.sqlite'}")
    failed = c["error"] + c["timeout"]
    if failed:
        typer.echo(f"error: {failed} of {c['total']} runs failed ({c['error']} errors, {c['timeout']} timeouts); "
                   f"see `bsi-icp results {out} --status error`", err=True)
        raise typer.Exit(1)


def results_cmd(
    db: Path = typer.Argument(..., help="a sweep's sweep.sqlite or its output folder"),
    csv: Optional[Path] = typer.Option(None, "--csv", help="export every run to this CSV file"),
    parquet: Optional[Path] = typer.Option(None, "--parquet", help="export every run to this Parquet file"),
    status: Optional[str] = typer.Option(None, "--status", help="only runs with this status: ok, error, timeout"),
):
    """List the runs of a sweep; export them as CSV or Parquet (one column per parameter, metric, stage)."""
    from bsi_icp.atomic import output_file
    from bsi_icp.sweep import export
    from bsi_icp.sweep.store import STATUSES, open_store

    if status is not None and status not in STATUSES:
        from bsi_icp.errors import ConfigError

        raise ConfigError(f"--status {status!r}: choose one of {', '.join(STATUSES)}")
    for path, option in ((csv, "--csv"), (parquet, "--parquet")):
        if path is not None:
            output_file(path, option)
    with open_store(db) as store:
        rows = store.rows("WHERE status = ?", (status,)) if status else store.rows()
    if csv:
        export.to_csv(rows, csv)
        typer.echo(f"{len(rows)} runs -> {csv}")
    if parquet:
        export.to_parquet(rows, parquet)
        typer.echo(f"{len(rows)} runs -> {parquet}")
    if not csv and not parquet:
        export.print_table(rows)


def report_cmd(
    db: Path = typer.Argument(..., help="a sweep's sweep.sqlite or its output folder"),
    out: Path = typer.Option(Path("report.html"), "-o", "--out", help="report file"),
    fmt: str = typer.Option("html", "--format", help="html (one self-contained file) or md"),
    pair: Optional[str] = typer.Option(None, "--pair", help="pair of the distortion distribution, e.g. a10->a13"),
    compare: Optional[str] = typer.Option(None, "--compare", help="two methods to compare, e.g. bsi,baseline"),
    render: Optional[List[str]] = typer.Option(None, "--render", help="pair to render (repeatable)"),
    max_renders: int = typer.Option(2, "--max-renders", help="pairs rendered when --render is not given"),
    fit: str = typer.Option("fit_rms", "--fit", help="x axis of the Figure 6 plots: fit_rms or fit_energy"),
):
    """Comparison report of a sweep: Figure 6 plots, per-run table, distributions, renders, timings."""
    import time

    from bsi_icp.atomic import output_file
    from bsi_icp.report.build import write_report

    output_file(out)
    t0 = time.perf_counter()
    methods = [m.strip() for m in compare.split(",") if m.strip()] if compare else None
    path = write_report(db, out, fmt=fmt, pair=pair, compare=methods, render_pairs=render, max_renders=max_renders,
                        fit_key=fit)
    typer.echo(f"report -> {path} ({time.perf_counter() - t0:.1f} s)")


def attach(app: typer.Typer) -> None:
    app.command("sweep")(sweep_cmd)
    app.command("results")(results_cmd)
    app.command("report")(report_cmd)


app = typer.Typer(add_completion=False, no_args_is_help=True, help="Dataset sweeps, results and reports.")
attach(app)


def main(argv: list[str] | None = None) -> None:
    """Standalone entry (``python -m bsi_icp.commands.sweep``)."""
    from bsi_icp.commands import run_app

    run_app(app, argv, "python -m bsi_icp.commands.sweep")


if __name__ == "__main__":
    main()
