"""Runner: SIGKILL at any moment then restart gives each run exactly once with its outputs;
crashes, hard exits and timeouts are recorded and the sweep goes on; finished runs are skipped."""

from __future__ import annotations

import importlib.util
import json
import os
import signal
import sqlite3
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from bsi_icp.sweep import config as cfgmod
from bsi_icp.sweep.plan import plan
from bsi_icp.sweep.runner import run_sweep
from bsi_icp.sweep.store import Store
from bsi_icp.sweep.surface import read_surface, write_surface

HAVE_REGISTRATION = importlib.util.find_spec("bsi_icp.registration.api") is not None


def sphere(sub: int = 1):
    """Icosphere (V, F) by midpoint subdivision, outward-oriented."""
    t = (1 + 5 ** 0.5) / 2
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t], [0, -1, -t], [0, 1, -t],
                  [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4], [11, 10, 2],
                  [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8], [3, 8, 9], [4, 9, 5],
                  [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(sub):
        edges = {}
        V = list(V)

        def mid(a, b):
            k = (min(a, b), max(a, b))
            if k not in edges:
                edges[k] = len(V)
                V.append((V[a] + V[b]) / 2)
            return edges[k]
        nf = []
        for a, b, c in F:
            ab, bc, ca = mid(a, b), mid(b, c), mid(c, a)
            nf += [[a, ab, ca], [b, bc, ab], [c, ca, bc], [ab, bc, ca]]
        V, F = np.array(V), np.array(nf)
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    return V, F


def make_dataset(folder: Path, names=("a1", "a2", "b1")) -> None:
    V, F = sphere(1)
    rng = np.random.default_rng(1)
    folder.mkdir(parents=True, exist_ok=True)
    for i, n in enumerate(names):
        W = V * (1 + 0.15 * i * np.array([1.0, 0.4, -0.2])) + 0.01 * rng.normal(size=V.shape)
        write_surface(folder / f"{n}.off", W, F)


def write_config(path: Path, methods: str, time_limit: float = 30, pairs: str = "within-series") -> Path:
    path.write_text(f"""name: kill
output: out
time_limit: {time_limit}
dataset:
  folder: data
  pattern: "*.off"
  pairs: {pairs}
  ground_truth: same-connectivity
methods:
{methods}
""")
    return path


SNAP = """  - name: snap
    params: {sleep: 0.4}
    grid: {alpha: [0.25, 0.5, 1.0]}
"""
BSI = """  - name: bsi
    params: {cage_tets: 100, iterations: 2, align: none, hks_eigenpairs: 10}
"""


def sweep_proc(cfg: Path) -> subprocess.Popen:
    return subprocess.Popen([sys.executable, "-m", "bsi_icp.commands.sweep", "sweep", str(cfg), "-q", "--workers", "2"],
                            cwd=cfg.parent, stdout=subprocess.PIPE, stderr=subprocess.PIPE)


def db_count(db: Path) -> int:
    if not db.exists():
        return 0
    try:
        with sqlite3.connect(db, timeout=5) as c:
            return c.execute("SELECT COUNT(*) FROM runs").fetchone()[0]
    except sqlite3.OperationalError:
        return 0


def workers_of(pid: int) -> list[int]:
    """Live worker processes started by the sweep process ``pid`` (from /proc)."""
    out = []
    for p in Path("/proc").iterdir():
        if not p.name.isdigit():
            continue
        try:
            cmd = (p / "cmdline").read_bytes()
            env = (p / "environ").read_bytes()
        except OSError:
            continue
        if b"bsi_icp.sweep.worker" in cmd and f"BSI_ICP_SWEEP_PARENT={pid}".encode() in env.split(b"\0"):
            stat = (p / "stat").read_text()
            if stat.rsplit(")", 1)[1].split()[0] != "Z":
                out.append(int(p.name))
    return out


def kill_when(proc: subprocess.Popen, db: Path, rows_at_least: int, deadline: float = 40.0) -> None:
    t0 = time.time()
    while db_count(db) < rows_at_least and proc.poll() is None and time.time() - t0 < deadline:
        time.sleep(0.05)
    assert proc.poll() is None, f"sweep ended before it could be killed: {proc.communicate()[1].decode()[-2000:]}"
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    t1 = time.time()
    while workers_of(proc.pid) and time.time() - t1 < 5:
        time.sleep(0.05)
    assert workers_of(proc.pid) == [], "worker processes outlived the killed sweep"


def check_complete(cfg_path: Path) -> list[dict]:
    cfg = cfgmod.load(cfg_path)
    expected = {r.run_key: r for r in plan(cfg)}
    out = cfg.output_dir
    with Store(out / "sweep.sqlite") as store:
        assert store.db.execute("PRAGMA integrity_check").fetchone()[0] == "ok"
        rows = store.rows()
    keys = [r["run_key"] for r in rows]
    assert len(keys) == len(set(keys)) == len(expected)
    assert set(keys) == set(expected)
    referenced = set()
    for r in rows:
        spec = expected[r["run_key"]]
        assert (r["pair"], r["method"], r["params"]) == (spec.pair, spec.method, spec.params)
        if r["status"] == "ok":
            d = out / r["output_dir"]
            run_json = json.loads((d / "run.json").read_text())
            assert run_json["run_key"] == r["run_key"]
            assert (d / run_json["deformed"]).is_file()
            V, _ = read_surface(d / run_json["deformed"])
            assert V.shape == read_surface(spec.source)[0].shape
            with np.load(d / "per_element.npz") as z:
                assert "isometric" in z.files
            referenced.add(d.resolve())
    on_disk = {p.resolve() for p in out.glob("runs/*/*") if p.is_dir()}
    assert on_disk == referenced, "an output folder exists that no row points at"
    assert not any((out / ".tmp").glob("*")), "stale temporary folders left behind"
    return rows


def test_sigkill_and_restart(tmp_path):
    make_dataset(tmp_path / "data")
    methods = SNAP + (BSI if HAVE_REGISTRATION else "")
    cfg = write_config(tmp_path / "sweep.yaml", methods)
    db = tmp_path / "out" / "sweep.sqlite"
    n_runs = len(plan(cfgmod.load(cfg)))

    p = sweep_proc(cfg)
    kill_when(p, db, rows_at_least=1)          # mid-sweep, runs in flight
    first = db_count(db)
    assert 1 <= first < n_runs
    p = sweep_proc(cfg)
    time.sleep(0.8)                            # somewhere in start-up, recovery or the next runs
    if p.poll() is None:
        p.send_signal(signal.SIGKILL)
        p.wait()
    started = time.time()
    p = sweep_proc(cfg)
    _, err = p.communicate(timeout=120)
    rows = check_complete(cfg)
    # exit 1 when a run of this start failed (a bsi run past its time limit on a loaded machine)
    failed = [r for r in rows if r["status"] != "ok" and r["finished_at"] >= started]
    assert p.returncode == (1 if failed else 0), err.decode()[-2000:]
    if failed:
        assert f"{len(failed)} of" in err.decode() and "runs failed" in err.decode()
    snap = [r for r in rows if r["method"] == "snap"]
    assert all(r["status"] == "ok" for r in snap), [r["error"] for r in snap if r["status"] != "ok"]
    # the snap with alpha=1 lands every vertex on its nearest target vertex: zero fit on equal-connectivity spheres
    full = [r for r in snap if r["params"]["alpha"] == 1.0]
    assert all(r["metrics"]["fit_rms"] < 1e-6 for r in full)

    # a fourth start finds nothing to do and changes nothing
    before = {r["run_key"]: r["finished_at"] for r in rows}
    p = sweep_proc(cfg)
    out, err = p.communicate(timeout=60)
    assert p.returncode == 0, err.decode()
    assert "already done" in out.decode()
    with Store(db) as store:
        assert {r["run_key"]: r["finished_at"] for r in store.rows()} == before


CRASHY = '''
import os, signal, time
def run(source, target, params, ground_truth=None, landmarks=None, seed=0):
    how = params.get("how")
    if how == "raise":
        raise RuntimeError("planned <failure> & co")
    if how == "exit":
        os._exit(3)
    if how == "segv":
        os.kill(os.getpid(), signal.SIGSEGV)
    if how == "hang":
        time.sleep(600)
    from bsi_icp.sweep.methods import run_snap
    return run_snap(source, target, {"alpha": 0.5})
'''


def test_failures_are_recorded_and_sweep_goes_on(tmp_path, monkeypatch):
    make_dataset(tmp_path / "data", names=("a1", "a2"))
    (tmp_path / "plug").mkdir()
    (tmp_path / "plug" / "crashy.py").write_text(CRASHY)
    monkeypatch.setenv("PYTHONPATH", str(tmp_path / "plug") + os.pathsep + os.environ.get("PYTHONPATH", ""))
    monkeypatch.syspath_prepend(str(tmp_path / "plug"))
    methods = """  - name: crashy
    kind: python:crashy:run
    grid: {how: [ok, raise, exit, segv, hang]}
"""
    # the limit leaves a loaded machine time to import the package in each worker
    cfg = cfgmod.load(write_config(tmp_path / "sweep.yaml", methods, time_limit=20))
    t0 = time.time()
    counts = run_sweep(cfg, workers=2, progress=False)
    assert time.time() - t0 < 150
    assert counts["total"] == 10 and counts["ok"] == 2 and counts["timeout"] == 2 and counts["error"] == 6
    with Store(cfg.output_dir / "sweep.sqlite") as store:
        rows = {(r["pair"], r["params"]["how"]): r for r in store.rows()}
    r = rows[("a1->a2", "raise")]
    assert r["status"] == "error" and "RuntimeError: planned <failure> & co" in r["error"] and r["output_dir"] is None
    assert "code 3" in rows[("a1->a2", "exit")]["error"]
    assert f"code {-signal.SIGSEGV}" in rows[("a1->a2", "segv")]["error"]
    assert rows[("a2->a1", "hang")]["status"] == "timeout"
    assert rows[("a2->a1", "ok")]["status"] == "ok"

    # a restart skips all of them; --retry-failed runs only the failed ones again (and replaces their rows)
    assert run_sweep(cfg, workers=2, progress=False)["skipped"] == 10
    monkeypatch.setattr(cfg.methods[0], "grid", {"how": ["ok", "raise"]})
    counts = run_sweep(cfg, workers=2, progress=False, retry_failed=True)
    assert counts["skipped"] == 2 and counts["error"] == 2
    with Store(cfg.output_dir / "sweep.sqlite") as store:
        assert store.count() == 10


@pytest.mark.slow
def test_dask_local_cluster_matches_local_pool(tmp_path):
    make_dataset(tmp_path / "data")
    cfg_a = cfgmod.load(write_config(tmp_path / "a.yaml", SNAP.replace("sleep: 0.4", "sleep: 0.0")))
    run_sweep(cfg_a, workers=2, progress=False, output=tmp_path / "local")
    run_sweep(cfg_a, cluster="local:2", progress=False, output=tmp_path / "dask")
    with Store(tmp_path / "local" / "sweep.sqlite") as a, Store(tmp_path / "dask" / "sweep.sqlite") as b:
        ra = {r["run_key"]: r["metrics"] for r in a.rows()}
        rb = {r["run_key"]: r["metrics"] for r in b.rows()}
    assert ra.keys() == rb.keys() and len(ra) == 6
    for k in ra:
        for m in ("fit_rms", "isometric_max", "gt_mean"):
            assert ra[k][m] == pytest.approx(rb[k][m], rel=1e-9, abs=1e-12)
