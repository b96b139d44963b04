"""Reports: self-contained HTML (no network resource, text escaped, sortable table) and
Markdown; 1,000 runs in under a minute; figures from real saved outputs."""

from __future__ import annotations

import base64
import math
import re
import time

import numpy as np

from bsi_icp.report.build import write_report
from bsi_icp.sweep import config as cfgmod
from bsi_icp.sweep import worker
from bsi_icp.sweep.plan import plan
from bsi_icp.sweep.store import Store

from test_sweep_kill import make_dataset, write_config


def synthetic(db, n_pairs: int = 250, seed: int = 0) -> None:
    """4 methods × n_pairs runs with metrics drawn so bsi has bounded distortion, no flips."""
    rng = np.random.default_rng(seed)
    with Store(db) as s:
        s.set_meta("name", "synthetic <sweep>")
        for p in range(n_pairs):
            for m, kind, elem in (("bsi", "bsi", "tet"), ("baseline", "baseline", "tet"),
                                  ("amberg", "nricp_amberg", "triangle"), ("cpd", "cpd", "triangle")):
                fit = float(rng.uniform(0.005, 0.05))
                flips = 0 if m == "bsi" else int(rng.poisson(3))
                metrics = {"fit_rms": fit, "fit_energy": fit ** 2, "isometric_mean": float(1 + rng.uniform(0, 0.3)),
                           "isometric_max": math.inf if flips else float(1.5 + rng.uniform(0, 1)),
                           "flipped": flips, "gt_mean": float(rng.uniform(0, 0.02))}
                status = "ok" if (p + len(m)) % 97 else "error"
                s.record({"run_key": f"{p}-{m}", "pair": f"s{p:03d}->t{p:03d}", "source": "/nowhere/s.off",
                          "target": "/nowhere/t.off", "ground_truth": "same-connectivity", "method": m, "kind": kind,
                          "params": {"solver": "<b>admm</b>", "k_max": 2.0}, "params_hash": "h", "seed": 0,
                          "status": status, "error": None if status == "ok" else "ValueError: x < 0 & <script>alert(1)</script>",
                          "element": elem, "metrics": metrics if status == "ok" else {},
                          "timings": {"align": 0.1, "cage": 0.5, "solve": float(rng.uniform(1, 9)), "total": 10.0},
                          "output_dir": None, "version": "0.1.0", "host": "h", "started_at": 0.0, "finished_at": 1.0,
                          "wall_s": 11.0})


def test_thousand_runs_under_a_minute_and_self_contained(tmp_path):
    db = tmp_path / "sweep.sqlite"
    synthetic(db)
    t0 = time.perf_counter()
    out = write_report(db, tmp_path / "r.html")
    took = time.perf_counter() - t0
    assert took < 60, took
    text = out.read_text()
    # self-contained: no external resource of any kind
    assert not re.search(r"""(src|href)\s*=\s*["'](https?:)?//""", text)
    assert "@import" not in text and "<link" not in text
    imgs = re.findall(r'src="data:image/png;base64,([^"]+)"', text)
    assert len(imgs) >= 2
    assert all(base64.b64decode(i)[:8] == b"\x89PNG\r\n\x1a\n" for i in imgs)
    # text is escaped: the only <script> is ours
    assert text.count("<script>") == 1 and "&lt;script&gt;alert(1)&lt;/script&gt;" in text
    assert "&lt;b&gt;admm&lt;/b&gt;" in text and "synthetic &lt;sweep&gt;" in text
    # one table row per run in the sortable table
    table = text[text.index('<table class="sortable" id="runs">'):]
    table = table[:table.index("</table>")]
    assert table.count("<tr>") == 1 + 1000
    assert "∞" in table


def test_markdown(tmp_path):
    db = tmp_path / "sweep.sqlite"
    synthetic(db, n_pairs=5)
    out = write_report(db, tmp_path / "r.md", fmt="md")
    text = out.read_text()
    assert text.startswith("# bsi-icp sweep report: synthetic \\<sweep\\>")
    links = re.findall(r"\]\((r_files/[^)]+\.png)\)", text)
    assert links and all((tmp_path / l).is_file() for l in links)
    assert "\\<b\\>admm\\</b\\>" in text


def test_report_from_real_runs(tmp_path):
    """Distribution and renders come from the runs' saved outputs."""
    make_dataset(tmp_path / "data", names=("a1", "a2"))
    methods = """  - name: snap
  - name: snap_half
    kind: snap
    params: {alpha: 0.25}
"""
    cfg = cfgmod.load(write_config(tmp_path / "sweep.yaml", methods))
    out_root = cfg.output_dir
    with Store(out_root / "sweep.sqlite") as store:      # the worker's code path, in this process
        for i, r in enumerate(plan(cfg)):
            job = {**r.to_dict(), "out_root": str(out_root), "tmp_dir": str(out_root / ".tmp" / str(i)),
                   "version": "test"}
            row = worker.run(job)
            assert row["status"] == "ok", row["error"]
            store.record(row)
    out = write_report(cfg.output_dir, tmp_path / "r.html", pair="a2->a1", compare=["snap", "snap_half"])
    text = out.read_text()
    assert "Pair a2-&gt;a1: isometric distortion of every element, snap vs snap_half." in text
    assert "No run has a saved deformed mesh" not in text
    # fig6, distribution, 2 renders and 2 distance maps, timings
    assert len(re.findall(r'src="data:image/png;base64,', text)) == 7
    for p in ("a1-&gt;a2", "a2-&gt;a1"):
        assert f"{p}: deformed source per method, coloured by the distance of each vertex to the target" in text


def _rotation(axis, angle) -> np.ndarray:
    a = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(angle) * K + (1 - np.cos(angle)) * K @ K


def test_render_rest_of_a_registration_run_is_the_aligned_source(tmp_path):
    """A registration run's deformed source is in the target's frame (after a similarity);
    measured against the raw source, a half turn reverses every normal. The report measures
    it against the aligned source: from the run's alignment.txt, else a fitted similarity."""
    from bsi_icp.metrics import triangle_distortion
    from bsi_icp.report.data import SweepData, rest_shape, similarity_fit

    rng = np.random.default_rng(1)
    S = rng.normal(size=(60, 3))
    F = np.array([[i, i + 1, i + 2] for i in range(58)])
    R = _rotation([1, 2, 0.5], 2.8)
    M = np.eye(4)
    M[:3, :3], M[:3, 3] = 1.7 * R, [3.0, -1.0, 0.5]
    D = S @ M[:3, :3].T + M[:3, 3]
    assert triangle_distortion(S, D, F)["flipped"].sum() > 0        # the naive measure is wrong
    assert np.allclose(similarity_fit(S, D), M, atol=1e-9)
    data = SweepData("t", tmp_path, [], {})
    (tmp_path / "run").mkdir()
    tet_row = {"output_dir": "run", "element": "tet"}
    rest = rest_shape(data, tet_row, S, D)                           # no alignment.txt: fitted
    per = triangle_distortion(rest, D, F)
    assert per["flipped"].sum() == 0 and np.allclose(per["isometric"], 1.0)
    M2 = M.copy()
    M2[:3, 3] += 1.0
    np.savetxt(tmp_path / "run" / "alignment.txt", M2)               # the saved one wins
    assert np.allclose(rest_shape(data, tet_row, S, D), S @ M2[:3, :3].T + M2[:3, 3])
    assert rest_shape(data, {"output_dir": None, "element": "triangle"}, S, D) is S
