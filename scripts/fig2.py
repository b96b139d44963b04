"""Reproduce Figure 2 (a)-(i) on the 30×5×5 bar and Figure 1 (eqc cube); table + pictures.

    python scripts/fig2.py                      # run every config, then the report
    python scripts/fig2.py --only a,b,i         # a subset (letters of fig2_*, 'fig1' for the cube)
    python scripts/fig2.py --report-only        # table and pictures from results already in --out
    python scripts/fig2.py --solver clarabel    # backend (default admm when importable)

Each config runs as ``bsi-icp deform`` does (same outputs in OUT/<config>/). The report
reads them back (metrics.json, history.json, deformed.vtu), recomputes the per-tet
distortions from the deformed points, and writes OUT/fig2_table.{md,json},
docs/img/fig2_*.png (each result colored by conformal distortion σmax/σmin) and
docs/img/fig2_eqc_hist.png (distribution of the per-tet conformal distortion of eqc vs lscm,
the paper's inset), and checks the issue-2 acceptance statements on the bar.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import traceback
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bsi_icp import metrics  # noqa: E402
from bsi_icp.config_io import load_config  # noqa: E402
from bsi_icp.deform import DeformConfig, deform, write_outputs  # noqa: E402
from bsi_icp.errors import InfeasibleError, SolverError  # noqa: E402
from bsi_icp.sv.solvers import get_solver  # noqa: E402

CONFIGS = ROOT / "configs" / "paper"
LABELS = {"a": "arap", "b": "arap, bcd k=2", "c": "arap, bsi k=√2", "d": "aaap", "e": "aaap, bcd k=2",
          "f": "aaap, bsi k=√2", "g": "lscm", "h": "l1cm", "i": "eqc", "fig1": "eqc cube (Fig. 1)"}


def default_solver() -> str:
    try:
        from bsi_icp.sv.solvers.admm import AdmmSolver  # noqa: F401
    except Exception:
        return "clarabel"
    return "admm"


def config_files(only: str | None) -> list[Path]:
    files = sorted(CONFIGS.glob("fig2_*.yaml")) + [CONFIGS / "fig1_eqc_cube.yaml"]
    if not only:
        return files
    want = [w.strip() for w in only.split(",") if w.strip()]
    unknown = [w for w in want if not any(key_of(f) == w or f.stem == w for f in files)]
    if unknown:
        raise SystemExit(f"--only: unknown config {', '.join(unknown)} (letters a..i, fig1 or file stems)")
    return [f for w in want for f in files if key_of(f) == w or f.stem == w]  # in the order given


def key_of(path: Path) -> str:
    """'a'..'i' for fig2_<letter>_*, 'fig1' for the cube."""
    return path.stem.split("_")[1] if path.stem.startswith("fig2_") else "fig1"


class RetryLooser:
    """Clarabel at its default tolerance; a step it stops on with a numerical status (not
    infeasibility) is re-solved once at ``tol`` (Clarabel's own advice). Counted in ``retries``."""

    def __init__(self, primary, tol: float = 1e-7):
        self.primary, self.tol, self.retries = primary, tol, 0
        self.name = primary.name
        self._fallback = None

    def solve(self, problem, warm=None):
        try:
            return self.primary.solve(problem, warm=warm)
        except InfeasibleError:
            raise
        except SolverError:
            from bsi_icp.sv.solvers.clarabel import ClarabelSolver

            self.retries += 1
            self._fallback = self._fallback or ClarabelSolver(tol=self.tol)
            return self._fallback.solve(problem, warm=None)


# ------------------------------------------------------------------------------------ run
def run_one(path: Path, out: Path, solver_name: str, overrides: dict) -> dict:
    cfg = load_config(path, DeformConfig, {"solver": solver_name, **overrides})
    solver = get_solver(cfg.solver)
    if cfg.solver == "clarabel":
        solver = RetryLooser(solver)
    t0 = time.perf_counter()

    def progress(e):
        if "outer" in e:
            print(f"  [{path.stem}] eqc outer {e['outer']} k={e['k']:.6g} tau={e['tau']:.3g} "
                  f"measured={e['measured']:.6g} rounds={e['rounds']} t={time.perf_counter() - t0:.0f}s", flush=True)
        else:
            print(f"  [{path.stem}] round {e['round']:2d} objective={e['objective']:.8g} "
                  f"max|dA|={e['max_change']:.3g} {e['seconds']:.1f}s", flush=True)

    result = deform(cfg, base=path.parent, progress=progress, solver=solver)
    result["metrics"]["clarabel_retries"] = getattr(solver, "retries", 0)
    write_outputs(out / path.stem, result, cfg)
    m = result["metrics"]
    print(f"[{path.stem}] done: conformal max {m['conformal_max']:.6g}, flipped {m['flipped']}, "
          f"{m['rounds']} rounds, {m['seconds']:.0f}s", flush=True)
    return m


# --------------------------------------------------------------------------------- report
def read_result(folder: Path) -> dict | None:
    """metrics, history and per-tet values recomputed from deformed.vtu (None if absent)."""
    import meshio

    if not (folder / "metrics.json").is_file():
        return None
    m = json.loads((folder / "metrics.json").read_text())
    hist = json.loads((folder / "history.json").read_text())
    rest, dfm = meshio.read(folder / "rest.vtu"), meshio.read(folder / "deformed.vtu")
    from bsi_icp.mesh.tetmesh import TetMesh

    mesh = TetMesh(rest.points, rest.cells_dict["tetra"])
    U = np.asarray(dfm.points, dtype=float)
    scale = m.get("scale")
    per = metrics.tet_distortion(mesh.jacobians(U), scale if isinstance(scale, float) else None)
    return {"metrics": m, "history": hist, "mesh": mesh, "U": U, "per": per, "free": free_tets(folder, mesh)}


def free_tets(folder: Path, mesh) -> np.ndarray:
    """Tets with at least one vertex outside every handle, ``(m,) bool`` (handle tets are rigid
    or prescribed, so they say nothing about how evenly the optimizer spreads distortion)."""
    from bsi_icp.deform import handle_targets

    cfg = DeformConfig.model_validate(__import__("yaml").safe_load((folder / "config.yaml").read_text()))
    idx, _ = handle_targets(mesh.V, cfg.handles)
    inside = np.zeros(mesh.n, dtype=bool)
    inside[idx] = True
    return ~inside[mesh.T].all(axis=1)


def table_row(key: str, name: str, r: dict) -> dict:
    m, per = r["metrics"], r["per"]
    conf = per["conformal"]
    free = r["free"]
    cf = conf[free]
    free95 = float(np.percentile(cf, 95) - np.percentile(cf, 5)) if np.isfinite(cf).all() else float("inf")
    freemm = float(cf.max() - cf.min()) if np.isfinite(cf).all() else float("inf")
    finite = np.isfinite(conf)
    spread95 = float(np.percentile(conf, 95) - np.percentile(conf, 5)) if finite.all() else float("inf")
    spread = float(conf.max() - conf.min()) if finite.all() else float("inf")
    rounds = m.get("inner_rounds", m["rounds"])
    return {"key": key, "config": name, "label": LABELS.get(key, name), "energy": m["energy"],
            "space": m["space"], "k": m["k"], "conformal_max": float(conf.max()),
            "conformal_mean": m["conformal_mean"], "isometric_max": float(per["isometric"].max()),
            "sigma_min": float(per["sigma_min"].min()), "sigma_max": float(per["sigma_max"].max()),
            "scale": m["scale"], "flipped": int(per["flipped"].sum()), "rounds": int(rounds),
            "eqc_outer": m.get("eqc_outer"), "seconds": m["seconds"], "spread_p95_p5": spread95,
            "spread_max_min": spread, "free_spread_p95_p5": free95, "free_spread_max_min": freemm,
            "free_tets": int(free.sum()), "solver": m["solver"], "tets": m["tets"],
            "free_median": float(np.median(cf)),
            "free_within_10": float(np.mean(cf >= 0.9 * conf.max())) if np.isfinite(cf).all() else 0.0,
            "free_within_5": float(np.mean(cf >= 0.95 * conf.max())) if np.isfinite(cf).all() else 0.0,
            "clarabel_retries": m.get("clarabel_retries", 0), "handle_residual": m.get("handle_residual")}


def fmt(v, nd=4) -> str:
    if v is None:
        return "–"
    if isinstance(v, float):
        if not np.isfinite(v):
            return "∞"
        return f"{v:.{nd}g}"
    return str(v)


def markdown_table(rows: list[dict]) -> str:
    head = ["config", "energy", "space", "k", "conformal max", "conformal mean", "isometric max",
            "σmin", "σmax", "scale s", "flips", "rounds", "seconds", "spread p95−p5", "spread max−min", "free spread p95−p5", "free spread max−min", "handle res."]
    lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
    for r in rows:
        rounds = f"{r['rounds']}" + (f" ({r['eqc_outer']} outer)" if r.get("eqc_outer") else "")
        k = fmt(r["k"], 7) if r["space"] in ("bcd", "bsi", "bi", "eqc") else "–"
        lines.append("| " + " | ".join([
            f"{r['key']}: {r['label']}", r["energy"], r["space"], k, fmt(r["conformal_max"], 7),
            fmt(r["conformal_mean"]), fmt(r["isometric_max"]), fmt(r["sigma_min"]), fmt(r["sigma_max"]),
            fmt(r["scale"]), str(r["flipped"]), rounds, f"{r['seconds']:.0f}",
            fmt(r["spread_p95_p5"]), fmt(r["spread_max_min"]), fmt(r["free_spread_p95_p5"]),
            fmt(r["free_spread_max_min"]), fmt(r["handle_residual"], 2)]) + " |")
    return "\n".join(lines) + "\n"


def acceptance(rows: dict, results: dict) -> list[dict]:
    """The issue-2 statements on the bar, each with the measured numbers and pass/fail."""
    out = []

    def add(name, ok, detail):
        out.append({"check": name, "pass": bool(ok), "detail": detail})

    if "a" in rows:
        r = rows["a"]
        conf = results["a"][1]["per"]["conformal"]
        worst = float(conf[np.isfinite(conf)].max()) if np.isfinite(conf).any() else float("inf")
        add("arap (a) unconstrained has flips or conformal > 10", r["flipped"] > 0 or r["conformal_max"] > 10,
            f"flips {r['flipped']}, conformal max {fmt(r['conformal_max'], 6)} "
            f"(over unflipped tets {fmt(worst, 6)})")
    for key in ("b", "e"):
        if key in rows:
            r = rows[key]
            add(f"bcd k=2 ({key}): conformal max ≤ 2(1+1e-6), no flip",
                r["conformal_max"] <= 2 * (1 + 1e-6) and r["flipped"] == 0,
                f"conformal max {fmt(r['conformal_max'], 10)}, flips {r['flipped']}")
    for key in ("c", "f"):
        if key in rows:
            r, s = rows[key], rows[key]["scale"]
            lo, hi = s / np.sqrt(2), s * np.sqrt(2)
            ok = r["sigma_min"] >= lo * (1 - 1e-6) and r["sigma_max"] <= hi * (1 + 1e-6) and r["flipped"] == 0
            add(f"bsi k=√2 ({key}): σ within [s/√2, s√2]", ok,
                f"s {fmt(s, 7)}: σ ∈ [{fmt(r['sigma_min'], 7)}, {fmt(r['sigma_max'], 7)}] vs "
                f"[{fmt(lo, 7)}, {fmt(hi, 7)}]")
    if "i" in rows:
        r = rows["i"]
        others = [rows[k]["conformal_max"] for k in "abcdefgh" if k in rows]
        best = min(others) if others else float("nan")
        add("eqc (i) ≤ (1+1e-3) × smallest other fig2 conformal max", r["conformal_max"] <= (1 + 1e-3) * best,
            f"eqc {fmt(r['conformal_max'], 7)}, smallest other {fmt(best, 7)}")
        if "g" in rows:
            g = rows["g"]
            add("eqc (i) clearly below lscm (g)", r["conformal_max"] < 0.95 * g["conformal_max"],
                f"eqc {fmt(r['conformal_max'], 7)} vs lscm {fmt(g['conformal_max'], 7)}")
        # the paper's observation: "most tets having distortion just below the maximal value"
        add("eqc (i) almost constant distortion: median of the free tets ≥ 0.97 × max and ≥ 90% of "
            "them within 10% of the max",
            r["free_median"] >= 0.97 * r["conformal_max"] and r["free_within_10"] >= 0.9,
            f"free tets ({r['free_tets']}): median {fmt(r['free_median'])} (max {fmt(r['conformal_max'])}), "
            f"{100 * r['free_within_10']:.1f}% within 10%, {100 * r['free_within_5']:.1f}% within 5%, "
            f"p95−p5 {fmt(r['free_spread_p95_p5'])}, max−min {fmt(r['free_spread_max_min'])}; all tets: "
            f"p95−p5 {fmt(r['spread_p95_p5'])} (lscm free tets: "
            f"{100 * rows['g']['free_within_10']:.1f}% within 10%, p95−p5 {fmt(rows['g']['free_spread_p95_p5'])}; "
            f"bcd (b): {100 * rows['b']['free_within_10']:.1f}%, {fmt(rows['b']['free_spread_p95_p5'])})"
            if "g" in rows and "b" in rows else "")
    return out


def render(results: dict, img: Path, vmax: float) -> list[Path]:
    from bsi_icp import viz

    img.mkdir(parents=True, exist_ok=True)
    written = []
    for key, (name, r) in results.items():
        path = img / f"{name}.png"
        title = f"{key}: {LABELS.get(key, name)} — conformal max {fmt(float(r['per']['conformal'].max()), 5)}"
        viz.render_tetmesh(r["U"], r["mesh"].T, r["per"]["conformal"], path, title=title,
                           label="conformal distortion σmax/σmin", vmin=1.0, vmax=vmax,
                           bad=r["per"]["flipped"].astype(bool))
        written.append(path)
    if "g" in results and "i" in results:
        path = img / "fig2_eqc_hist.png"
        viz.histogram({"lscm (g)": results["g"][1]["per"]["conformal"],
                       "eqc (i)": results["i"][1]["per"]["conformal"]}, path,
                      weights={"lscm (g)": results["g"][1]["mesh"].volumes,
                               "eqc (i)": results["i"][1]["mesh"].volumes},
                      xlabel="per-tet conformal distortion σmax/σmin (log scale)",
                      title="eqc vs lscm on the bar", log=True)
        written.append(path)
    return written


def report(out: Path, img: Path, vmax: float, docs: Path | None = None) -> int:
    results, rows = {}, {}
    for f in config_files(None):
        r = read_result(out / f.stem)
        if r is None:
            continue
        key = key_of(f)
        results[key] = (f.stem, r)
        rows[key] = table_row(key, f.stem, r)
    if not rows:
        print(f"no results under {out}; run without --report-only first", file=sys.stderr)
        return 1
    checks = acceptance(rows, results)
    md = markdown_table(list(rows.values()))
    md += "\n" + "\n".join(f"- {'PASS' if c['pass'] else 'FAIL'}: {c['check']} — {c['detail']}" for c in checks) + "\n"
    eq = {k: [h["eqc"] for h in r["history"]] for k, (_, r) in results.items() if r["metrics"]["energy"] == "eqc"}
    for k, hist in eq.items():
        md += f"\neqc history ({k}): " + "; ".join(
            f"k={h['k']:.6g} τ={h['tau']:.3g} → {h['measured']:.6g} ({h['rounds']} rounds)" for h in hist) + "\n"
    (out / "fig2_table.md").write_text(md)
    from bsi_icp.atomic import write_json

    write_json(out / "fig2_table.json", {"rows": list(rows.values()), "acceptance": checks, "eqc_history": eq})
    written = render(results, img, vmax)
    if docs is not None:
        write_docs(docs, md, results, img)
    print(md)
    print("wrote", out / "fig2_table.md", out / "fig2_table.json", *[str(p) for p in written])
    return 0


MARKER = "<!-- FIG2-RESULTS -->"


def write_docs(docs: Path, md: str, results: dict, img: Path) -> None:
    """Replace everything after MARKER in ``docs`` with the measured table and the pictures."""
    import os

    text = docs.read_text()
    if MARKER not in text:
        raise SystemExit(f"{docs}: no {MARKER} line to put the results after")
    rel = Path(os.path.relpath(img, docs.parent))
    solvers = sorted({r["metrics"]["solver"] for _, r in results.values()})
    body = [MARKER, "", f"Measured by `python scripts/fig2.py` (backend {', '.join(solvers)}; distortions "
            "recomputed from the points of each `deformed.vtu`; ∞ = flipped tets present; rounds = "
            "Algorithm-2 rounds, for eqc all inner rounds of its outer iterations):", "", md, ""]
    pics = [f'<img src="{rel / (name + ".png")}" width="32%" alt="{key}: {LABELS.get(key, name)}">'
            for key, (name, _) in results.items()]
    body += ["Boundary faces colored by the conformal distortion of their tet (scale 1 to --vmax, "
             "flipped tets magenta):", ""]
    body += [" ".join(pics[i:i + 3]) for i in range(0, len(pics), 3)]
    if (img / "fig2_eqc_hist.png").is_file() and "g" in results and "i" in results:
        body += ["", "Distribution of the per-tet conformal distortion (volume weighted) of lscm and eqc, "
                 "the paper's inset; triangles mark the maxima:", "",
                 f"![eqc vs lscm]({rel / 'fig2_eqc_hist.png'})"]
    docs.write_text(text.split(MARKER)[0] + "\n".join(body) + "\n")


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--solver", default=None, help="admm (default when importable), clarabel, cvxpy[:SOLVER]")
    ap.add_argument("--only", default=None, help="comma list of letters a..i and/or fig1")
    ap.add_argument("--out", type=Path, default=ROOT / "out" / "fig2")
    ap.add_argument("--img", type=Path, default=ROOT / "docs" / "img")
    ap.add_argument("--max-rounds", type=int, default=None, help="override every config's max_rounds")
    ap.add_argument("--eps", type=float, default=None, help="override every config's eps")
    ap.add_argument("--vmax", type=float, default=2.5, help="top of the conformal color scale")
    ap.add_argument("--docs", type=Path, default=None,
                    help="also write the table and pictures into this markdown file after " + MARKER)
    ap.add_argument("--report-only", action="store_true")
    ap.add_argument("--no-report", action="store_true")
    a = ap.parse_args(argv)
    solver = a.solver or default_solver()
    overrides = {k: v for k, v in {"max_rounds": a.max_rounds, "eps": a.eps}.items() if v is not None}
    failed = []
    if not a.report_only:
        print(f"solver {solver}", flush=True)
        for f in config_files(a.only):
            try:
                run_one(f, a.out, solver, overrides)
            except Exception as exc:  # keep going: one failed config must not lose the others
                traceback.print_exc()
                print(f"[{f.stem}] FAILED: {type(exc).__name__}: {exc}", flush=True)
                failed.append(f.stem)
    rc = 0 if a.no_report else report(a.out, a.img, a.vmax, a.docs)
    return 1 if failed else rc


if __name__ == "__main__":
    sys.exit(main())
