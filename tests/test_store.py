"""Results store: one row per run key, JSON round trips (inf included), recovery after an
interruption, exports."""

from __future__ import annotations

import csv
import json
import math

import pytest

from bsi_icp.sweep.export import to_csv, to_parquet
from bsi_icp.sweep.runner import recover
from bsi_icp.sweep.store import Store, flatten, open_store
from bsi_icp.errors import InputError


def row(key: str, status: str = "ok", out: str | None = None, **metrics) -> dict:
    return {"run_key": key, "pair": "a->b", "source": "/d/a.off", "target": "/d/b.off", "ground_truth": None,
            "method": "bsi", "kind": "bsi", "params": {"k_max": 2.0, "steps": [[1, 2, 3, 4]]}, "params_hash": "h" + key,
            "seed": 0, "status": status, "error": None if status == "ok" else "boom", "element": "tet",
            "metrics": metrics, "timings": {"solve": 1.5, "total": 2.0}, "output_dir": out, "version": "0.1.0",
            "host": "h", "started_at": 1.0, "finished_at": 3.0, "wall_s": 2.0}


def test_record_once_and_round_trip(tmp_path):
    with Store(tmp_path / "s.sqlite") as s:
        assert s.record(row("k1", isometric_max=math.inf, fit_rms=0.01, flipped=3))
        assert not s.record(row("k1", fit_rms=0.5))          # a run is recorded once
        assert s.count() == 1
        r = s.rows()[0]
        assert r["metrics"] == {"isometric_max": math.inf, "fit_rms": 0.01, "flipped": 3}
        assert r["params"] == {"k_max": 2.0, "steps": [[1, 2, 3, 4]]}
        assert s.record(row("k1", "error"), replace=True)       # --retry-failed replaces
        assert s.count() == 1 and s.rows()[0]["status"] == "error"
        with pytest.raises(Exception):
            s.record(row("k2", "weird"))                        # status is constrained
        assert s.count() == 1


def test_transaction_rolls_back(tmp_path):
    with Store(tmp_path / "s.sqlite") as s:
        with pytest.raises(RuntimeError):
            with s.transaction() as db:
                db.execute("INSERT INTO meta VALUES ('x', 'y')")
                raise RuntimeError
        assert "x" not in s.meta()


def test_reopen_by_folder(tmp_path):
    with Store(tmp_path / "sweep.sqlite") as s:
        s.record(row("k1"))
    with open_store(tmp_path) as s:
        assert s.count() == 1
    with pytest.raises(InputError):
        open_store(tmp_path / "nothing")


def test_recover_folder_without_row_and_row_without_folder(tmp_path):
    out = tmp_path
    # a run renamed into place whose row was never committed (the sweep died in between)
    d = out / "runs" / "a__b" / "bsi-1"
    d.mkdir(parents=True)
    (d / "run.json").write_text(json.dumps(row("k_orphan", out="runs/a__b/bsi-1", fit_rms=0.2)))
    # a stale temporary folder
    (out / ".tmp" / "k_x-123").mkdir(parents=True)
    with Store(out / "sweep.sqlite") as s:
        s.record(row("k_gone", out="runs/a__b/bsi-2"))     # its folder was deleted by hand
        s.record(row("k_err", "error"))
        counts = recover(out, s)
        assert counts == {"recovered": 1, "forgotten": 1}
        rows = {r["run_key"]: r for r in s.rows()}
    assert set(rows) == {"k_orphan", "k_err"}
    assert rows["k_orphan"]["metrics"]["fit_rms"] == 0.2
    assert not (out / ".tmp").exists()


def test_exports(tmp_path):
    rows_ = [row("k1", out="runs/x", fit_rms=0.1, isometric_max=math.inf), row("k2", "error")]
    with Store(tmp_path / "s.sqlite") as s:
        for r in rows_:
            s.record(r)
        rows = s.rows()
    to_csv(rows, tmp_path / "r.csv")
    with open(tmp_path / "r.csv") as fh:
        got = list(csv.DictReader(fh))
    assert [g["run_key"] for g in got] == ["k1", "k2"]
    assert float(got[0]["metrics.fit_rms"]) == 0.1 and got[0]["metrics.isometric_max"] == "inf"
    assert got[1]["metrics.fit_rms"] == "" and json.loads(got[0]["params.steps"]) == [[1, 2, 3, 4]]
    pq = pytest.importorskip("pyarrow.parquet")
    to_parquet(rows, tmp_path / "r.parquet")
    t = pq.read_table(tmp_path / "r.parquet").to_pylist()
    assert t[0]["metrics.fit_rms"] == 0.1 and t[1]["metrics.fit_rms"] is None
    assert t[0]["metrics.isometric_max"] == math.inf
    assert set(flatten(rows[0])) <= set(t[0])


def test_a_file_that_is_not_a_database_is_an_input_error(tmp_path):
    bad = tmp_path / "sweep.sqlite"
    bad.write_text("not a database\n")
    for opener in (open_store, Store):     # reading (results, report) and the sweep's writer
        with pytest.raises(InputError, match=r"sweep.sqlite: not a bsi-icp results store \(SQLite: file is not a"):
            opener(tmp_path) if opener is open_store else opener(bad)
    assert bad.read_text() == "not a database\n"


def test_another_sqlite_database_is_refused_and_left_as_it_was(tmp_path):
    import sqlite3

    other = tmp_path / "other.sqlite"
    with sqlite3.connect(other) as c:
        c.execute("CREATE TABLE x (a)")
    before = other.read_bytes()
    with pytest.raises(InputError, match="without its runs table"):
        open_store(other)
    assert other.read_bytes() == before      # no table created, journal mode unchanged


def test_a_sweep_store_opens_for_reading(tmp_path):
    with Store(tmp_path / "sweep.sqlite") as s:
        s.record(row("k1", fit_rms=0.01))
    with open_store(tmp_path) as s:
        assert [r["run_key"] for r in s.rows()] == ["k1"]
