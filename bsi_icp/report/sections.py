"""The content of a comparison report, independent of its format.

:func:`build` turns a sweep's store into a list of :class:`Section`, each a title and
blocks: :class:`Text`, :class:`Image` (PNG bytes) and :class:`Table` (header, rows of raw
values). ``html.py`` and ``markdown.py`` only lay these out.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Optional, Sequence, Union

import numpy as np

from bsi_icp.report import figures
from bsi_icp.report.data import SweepData, deformed_mesh, per_element, rest_shape


@dataclass
class Text:
    text: str


@dataclass
class Image:
    caption: str
    png: bytes
    name: str  # file stem for formats that write images beside the document


@dataclass
class Table:
    header: list[str]
    rows: list[list]
    sortable: bool = False
    id: str = ""
    wrap: tuple = ()  # indices of columns whose long text may wrap (HTML)


Block = Union[Text, Image, Table]


@dataclass
class Section:
    title: str
    blocks: list[Block] = field(default_factory=list)


def params_label(params: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in sorted(params.items())) or "defaults"


def split_params(rows: list[dict]) -> tuple[dict, dict]:
    """``(fixed, varying)`` per method: the parameters every run of a method shares (name ->
    value), and per method the names whose value differs between its runs."""
    fixed, varying = {}, {}
    for m in sorted({r["method"] for r in rows}):
        ps = [r["params"] for r in rows if r["method"] == m]
        names = set().union(*ps)
        same = {k: ps[0][k] for k in names if all(k in p and p[k] == ps[0][k] for p in ps)}
        fixed[m], varying[m] = same, sorted(names - set(same))
    return fixed, varying


def run_label(row: dict, many: bool) -> str:
    return f"{row['method']} [{params_label(row['params'])}]" if many else row["method"]


def _median(vals) -> float:
    v = np.array([x for x in vals if x is not None and isinstance(x, (int, float))], dtype=float)
    v = v[~np.isnan(v)]
    return float(np.median(v)) if len(v) else math.nan


def overview(data: SweepData) -> Section:
    sec = Section("Overview")
    by = {s: sum(r["status"] == s for r in data.rows) for s in ("ok", "error", "timeout")}
    versions = sorted({r["version"] or "?" for r in data.rows})
    sec.blocks.append(Text(f"Sweep {data.name}: {len(data.rows)} runs recorded ({by['ok']} ok, {by['error']} "
                           f"failed, {by['timeout']} timed out) over {len(data.pairs)} pairs and "
                           f"{len(data.methods)} methods; software version {', '.join(versions) or '?'}."))
    header = ["method", "kind", "element", "ok", "failed", "median fit_rms", "median isometric_mean",
              "median isometric_max", "runs with flips", "uncertified runs", "median gt_mean", "median total s"]
    rows = []
    for m in data.methods:
        sub = [r for r in data.rows if r["method"] == m]
        ok = [r for r in sub if r["status"] == "ok"]
        rows.append([m, sub[0]["kind"], ", ".join(sorted({r["element"] or "-" for r in ok})) or "-", len(ok),
                     len(sub) - len(ok),
                     _median(r["metrics"].get("fit_rms") for r in ok),
                     _median(r["metrics"].get("isometric_mean") for r in ok),
                     _median(r["metrics"].get("isometric_max") for r in ok),
                     sum(1 for r in ok if (r["metrics"].get("flipped") or 0) > 0),
                     sum(1 for r in ok if r["metrics"].get("certified") is False),
                     _median(r["metrics"].get("gt_mean") for r in ok),
                     _median(r["timings"].get("total") for r in ok)])
    sec.blocks.append(Table(header, rows))
    fixed, varying = split_params(data.rows)
    sec.blocks.append(Table(["method", "parameters shared by all its runs", "parameters that vary"],
                            [[m, params_label(fixed[m]), ", ".join(varying[m]) or "-"] for m in data.methods],
                            wrap=(1,)))
    return sec


def figure6_section(data: SweepData, fit_key: str) -> Section:
    sec = Section("Distortion and flips against fit (Figure 6)")
    ok = data.ok
    if not any(fit_key in r["metrics"] for r in ok):
        alt = "fit_rms" if fit_key != "fit_rms" else "fit_energy"
        if any(alt in r["metrics"] for r in ok):
            fit_key = alt
    sec.blocks.append(Text("One point per run. Flipped elements are tets for cage methods (bsi, baseline) and "
                           f"triangles for surface methods (peers). x axis: {fit_key}."))
    if ok:
        sec.blocks.append(Image("Figure 6", figures.figure6(ok, fit_key), "figure6"))
    else:
        sec.blocks.append(Text("No finished runs yet."))
    return sec


def runs_table(data: SweepData) -> Section:
    keys = data.metric_keys()
    _, varying = split_params(data.rows)
    header = ["pair", "method", "params", "status", "element"] + keys + ["total s", "output"]
    # a method's shared parameters are listed once in the overview; here only what varies
    rows = [[r["pair"], r["method"], params_label({k: r["params"][k] for k in varying[r["method"]] if k in r["params"]})
             if varying[r["method"]] else "as in overview", r["status"], r["element"] or ""]
            + [r["metrics"].get(k) for k in keys] + [r["timings"].get("total"), r["output_dir"] or ""]
            for r in data.rows]
    for row, r in zip(rows, data.rows):   # a run whose certificate failed is marked where it is listed
        if r["metrics"].get("certified") is False:
            row[3] = f"{r['status']}, NOT CERTIFIED"
    sec = Section("All runs")
    sec.blocks.append(Text("Click a column header to sort. Distortions of flipped elements are infinite; "
                           "ground-truth errors (gt_*) are given where source and target share connectivity. "
                           "params: the parameters that vary between a method's runs (the shared ones are in "
                           "the overview)."))
    sec.blocks.append(Table(header, rows, sortable=True, id="runs", wrap=(2,)))
    return sec


def _choose_compare(data: SweepData, compare: Optional[Sequence[str]]) -> list[str]:
    if compare:
        return list(compare)
    ms = [m for m in data.methods if any(r["method"] == m for r in data.ok)]
    if "bsi" in ms and "baseline" in ms:
        return ["bsi", "baseline"]
    return ms[:2]


def distribution_section(data: SweepData, pair: Optional[str], compare: Optional[Sequence[str]]) -> Section:
    sec = Section("Per-element distortion distribution")
    methods = _choose_compare(data, compare)
    candidates = [pair] if pair else data.pairs
    for p in candidates:
        runs = [r for r in data.ok if r["pair"] == p and r["method"] in methods]
        if {r["method"] for r in runs} >= set(methods[:2]) or pair:
            break
    else:
        runs, p = [], None
    series = {}
    many = len(runs) > len({r["method"] for r in runs})
    for r in runs:
        per = per_element(data, r)
        if per is not None and "isometric" in per:
            series[f"{run_label(r, many)} ({r['element']}s)"] = np.asarray(per["isometric"], dtype=float)
    if not series:
        sec.blocks.append(Text(f"No saved per-element data for methods {', '.join(methods)}"
                               + (f" on pair {pair}" if pair else "") + "."))
        return sec
    sec.blocks.append(Text(f"Pair {p}: isometric distortion of every element, {' vs '.join(methods)}."))
    sec.blocks.append(Image(f"distribution {p}", figures.distribution(series, f"{p}"), "distribution"))
    return sec


def renders_section(data: SweepData, render_pairs: Optional[Sequence[str]], max_renders: int) -> Section:
    sec = Section("Renders")
    pairs = list(render_pairs) if render_pairs else [p for p in data.pairs if any(r["pair"] == p for r in data.ok)]
    pairs = pairs[:max_renders] if not render_pairs else pairs
    done = 0
    for i, p in enumerate(pairs):
        deformed, rests, base = {}, {}, None
        for m in data.methods:
            run = next((r for r in data.ok if r["pair"] == p and r["method"] == m), None)
            if run is None:
                continue
            got = deformed_mesh(data, run)
            if got is None:
                continue
            base = base or got
            deformed[m] = got[2]
            rests[m] = rest_shape(data, run, got[0], got[2])
        if base is None:
            continue
        S, F, _, T, G = base
        sec.blocks.append(Image(f"{p}: source, deformed source per method (coloured by triangle distortion), target",
                                figures.renders(p, S, F, T, G, deformed, rests=rests),
                                f"render_{i}"))
        sec.blocks.append(Image(f"{p}: deformed source per method, coloured by the distance of each vertex to the "
                                f"target (over the target's diagonal)",
                                figures.distance_renders(p, F, T, G, deformed), f"distance_{i}"))
        done += 1
    if not done:
        sec.blocks.append(Text("No run has a saved deformed mesh to render."))
    return sec


def timing_section(data: SweepData) -> Section:
    sec = Section("Timing per stage and method")
    stages = data.stage_keys()
    ok = data.ok
    if not ok:
        sec.blocks.append(Text("No finished runs."))
        return sec
    sec.blocks.append(Image("mean seconds per stage", figures.timings(ok, stages), "timings"))
    rows = []
    for m in data.methods:
        sub = [r for r in ok if r["method"] == m]
        if not sub:
            continue
        rows.append([m, len(sub)] + [float(np.mean([r["timings"][s] for r in sub if s in r["timings"]]))
                                     if any(s in r["timings"] for r in sub) else None for s in stages + ["total"]]
                    + [float(np.mean([r["wall_s"] or 0 for r in sub]))])
    sec.blocks.append(Table(["method", "runs"] + [f"{s} s" for s in stages] + ["total s", "wall s (incl. start-up)"],
                            rows, sortable=True))
    return sec


def error_summary(error: Optional[str]) -> str:
    """First line of an error and, for a traceback, its last line (the exception)."""
    lines = [ln for ln in (error or "").strip().splitlines() if ln.strip()]
    if not lines:
        return ""
    return lines[0] if len(lines) == 1 or lines[-1] == lines[0] else f"{lines[0]} … {lines[-1].strip()}"


def failures_section(data: SweepData) -> Optional[Section]:
    bad = [r for r in data.rows if r["status"] != "ok"]
    if not bad:
        return None
    sec = Section("Failed runs")
    sec.blocks.append(Table(["pair", "method", "params", "status", "error"],
                            [[r["pair"], r["method"], params_label(r["params"]), r["status"], error_summary(r["error"])]
                             for r in bad],
                            sortable=True))
    return sec


def build(data: SweepData, pair: Optional[str] = None, compare: Optional[Sequence[str]] = None,
          render_pairs: Optional[Sequence[str]] = None, max_renders: int = 2, fit_key: str = "fit_rms") -> list[Section]:
    """Every section of the report of ``data``."""
    secs = [overview(data), figure6_section(data, fit_key), distribution_section(data, pair, compare),
            renders_section(data, render_pairs, max_renders), timing_section(data), runs_table(data)]
    fail = failures_section(data)
    return secs + ([fail] if fail else [])
