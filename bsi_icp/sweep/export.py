"""Store rows out: CSV, Parquet and a terminal table (``bsi-icp results``).

Exports have one row per run and one column per base field, parameter (``params.*``),
metric (``metrics.*``) and stage time (``timings.*``); columns missing from a run are empty.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from bsi_icp.atomic import atomic_path
from bsi_icp.sweep.store import flatten


def columns(flat: list[dict]) -> list[str]:
    cols: dict[str, None] = {}
    for r in flat:
        cols.update(dict.fromkeys(r))
    return list(cols)


def to_csv(rows: list[dict], path: str | Path) -> None:
    path = Path(path)
    flat = [flatten(r) for r in rows]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=columns(flat), restval="")
        w.writeheader()
        w.writerows(flat)


def to_parquet(rows: list[dict], path: str | Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = Path(path)
    flat = [flatten(r) for r in rows]
    cols = columns(flat)
    data = {}
    for c in cols:
        vals = [r.get(c) for r in flat]
        kinds = {type(v) for v in vals if v is not None}
        if kinds <= {int, float, bool} and kinds - {bool}:
            vals = [None if v is None else float(v) for v in vals] if float in kinds else vals
        elif len(kinds) > 1:
            vals = [None if v is None else str(v) for v in vals]
        data[c] = vals
    with atomic_path(path) as tmp:
        pq.write_table(pa.table(data), tmp)


def _fmt(v) -> str:
    if v is None:
        return ""
    if isinstance(v, float):
        return "inf" if math.isinf(v) else f"{v:.4g}"
    return str(v)


def print_table(rows: list[dict]) -> None:
    """A compact rich table: pair, method, params, status, key metrics, total seconds."""
    from rich.console import Console
    from rich.table import Table

    t = Table(title=f"{len(rows)} runs", show_lines=False)
    for c in ("pair", "method", "params", "status", "fit_rms", "iso mean", "iso max", "flipped", "gt_mean", "total s"):
        t.add_column(c, justify="left" if c in ("pair", "method", "params", "status") else "right")
    for r in rows:
        m = r["metrics"]
        params = ", ".join(f"{k}={v}" for k, v in sorted(r["params"].items()))
        t.add_row(r["pair"], r["method"], params, r["status"] if r["status"] == "ok" else f"[red]{r['status']}[/red]",
                  _fmt(m.get("fit_rms")), _fmt(m.get("isometric_mean")), _fmt(m.get("isometric_max")),
                  _fmt(m.get("flipped")), _fmt(m.get("gt_mean")), _fmt(r["timings"].get("total")))
    import sys

    Console(width=None if sys.stdout.isatty() else 200).print(t)
