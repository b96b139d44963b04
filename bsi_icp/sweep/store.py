"""The results store: one SQLite file per sweep, written by one process (the sweep's parent).

Table ``runs``, one row per finished run (primary key ``run_key``, so never two rows for one
run): pair, source, target, ground_truth, method (label), kind, params (JSON) and
params_hash, seed, status (``ok`` | ``error`` | ``timeout``), error, element (``tet`` |
``triangle``), metrics and timings (JSON objects), output_dir (relative to the sweep
output; NULL unless ok), version, host, started_at / finished_at (unix seconds), wall_s.
Table ``meta``: key/value (sweep name, config text, schema version).

Crash safety: every insert is one transaction (SQLite's journal makes it all-or-nothing), in
WAL mode so reports can read while a sweep writes. Output folders are renamed into place by
the worker *before* the row is committed; the row therefore never points at a missing or
partial folder, and a folder without a row (the parent died between rename and commit) is
recovered from its ``run.json`` on restart.
"""

from __future__ import annotations

import json
import math
import sqlite3
from pathlib import Path
from typing import Iterable, Optional

SCHEMA_VERSION = "1"

COLUMNS = ("run_key", "pair", "source", "target", "ground_truth", "method", "kind", "params", "params_hash",
           "seed", "status", "error", "element", "metrics", "timings", "output_dir", "version", "host",
           "started_at", "finished_at", "wall_s")
JSON_COLUMNS = ("params", "metrics", "timings")
STATUSES = ("ok", "error", "timeout")

_SCHEMA = f"""
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT);
CREATE TABLE IF NOT EXISTS runs (
    run_key TEXT PRIMARY KEY,
    pair TEXT NOT NULL, source TEXT NOT NULL, target TEXT NOT NULL, ground_truth TEXT,
    method TEXT NOT NULL, kind TEXT NOT NULL, params TEXT NOT NULL, params_hash TEXT NOT NULL,
    seed INTEGER NOT NULL,
    status TEXT NOT NULL CHECK (status IN {STATUSES!r}),
    error TEXT, element TEXT, metrics TEXT, timings TEXT, output_dir TEXT,
    version TEXT, host TEXT, started_at REAL, finished_at REAL, wall_s REAL
);
CREATE INDEX IF NOT EXISTS runs_pair_method ON runs (pair, method);
"""


def _json_default(o):
    if hasattr(o, "item"):
        return o.item()
    return str(o)


def _dumps(v) -> str:
    # NaN/inf are legal metrics (a flipped tet has infinite distortion); store them as strings JSON accepts
    def fix(x):
        if isinstance(x, float) and not math.isfinite(x):
            return "inf" if x > 0 else ("-inf" if x < 0 else "nan")
        if isinstance(x, dict):
            return {k: fix(y) for k, y in x.items()}
        if isinstance(x, (list, tuple)):
            return [fix(y) for y in x]
        return x
    return json.dumps(fix(v), sort_keys=True, default=_json_default)


def _loads(s: Optional[str]):
    if s is None:
        return None
    def fix(x):
        if isinstance(x, str) and x in ("inf", "-inf", "nan"):
            return float(x)
        if isinstance(x, dict):
            return {k: fix(y) for k, y in x.items()}
        if isinstance(x, list):
            return [fix(y) for y in x]
        return x
    return fix(json.loads(s))


class Store:
    """The SQLite results store of one sweep. Use as a context manager or call :meth:`close`."""

    def __init__(self, path: str | Path, create: bool = True):
        """Open the store at ``path``; ``create``: make it (or its tables) if absent, as the sweep
        does; otherwise (reading: results, report) a file without the ``runs`` table is refused
        and nothing is written to it. A file that is not an SQLite database, or not a store, is
        an :class:`~bsi_icp.errors.InputError`."""
        from bsi_icp.errors import InputError

        self.path = Path(path)
        if create:
            self.path.parent.mkdir(parents=True, exist_ok=True)
        self.db = sqlite3.connect(self.path, timeout=30, isolation_level=None)
        try:
            if not create:
                tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master WHERE type = 'table'")}
                if not {"runs", "meta"} <= tables:
                    raise InputError(f"{self.path}: not a bsi-icp results store (an SQLite database without its "
                                     "runs table); give the sweep's sweep.sqlite or its output folder")
                return
            self.db.execute("PRAGMA journal_mode=WAL")
            self.db.execute("PRAGMA synchronous=FULL")
            with self.transaction():
                for stmt in _SCHEMA.strip().split(";"):
                    if stmt.strip():
                        self.db.execute(stmt)
                self.db.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (SCHEMA_VERSION,))
        except sqlite3.DatabaseError as exc:
            self.db.close()
            raise InputError(f"{self.path}: not a bsi-icp results store (SQLite: {exc}); move the file away "
                             "or give another store") from None
        except InputError:
            self.db.close()
            raise

    def transaction(self):
        return _Transaction(self.db)

    def close(self) -> None:
        self.db.close()

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()

    # ---- meta
    def set_meta(self, key: str, value: str) -> None:
        with self.transaction():
            self.db.execute("INSERT OR REPLACE INTO meta VALUES (?, ?)", (key, value))

    def meta(self) -> dict:
        return dict(self.db.execute("SELECT key, value FROM meta"))

    # ---- runs
    def record(self, row: dict, replace: bool = False) -> bool:
        """Insert one run row in its own transaction; ``False`` if the key was already recorded
        (and ``replace`` is false). ``row`` has the COLUMNS; JSON columns may be dicts."""
        if row.get("status") not in STATUSES:  # OR IGNORE would also swallow the CHECK constraint
            raise ValueError(f"run {row.get('run_key')}: status {row.get('status')!r} is not one of {STATUSES}")
        vals = []
        for c in COLUMNS:
            v = row.get(c)
            vals.append(_dumps(v) if c in JSON_COLUMNS and v is not None else v)
        verb = "INSERT OR REPLACE" if replace else "INSERT OR IGNORE"
        with self.transaction():
            cur = self.db.execute(f"{verb} INTO runs ({', '.join(COLUMNS)}) VALUES ({', '.join('?' * len(COLUMNS))})",
                                  vals)
        return cur.rowcount > 0

    def delete(self, run_keys: Iterable[str]) -> None:
        with self.transaction():
            self.db.executemany("DELETE FROM runs WHERE run_key = ?", [(k,) for k in run_keys])

    def statuses(self) -> dict[str, str]:
        """run_key -> status of every recorded run."""
        return dict(self.db.execute("SELECT run_key, status FROM runs"))

    def rows(self, where: str = "", args: tuple = ()) -> list[dict]:
        """Every run row (JSON columns decoded), ordered by pair, method, params_hash."""
        cur = self.db.execute(f"SELECT {', '.join(COLUMNS)} FROM runs {where} ORDER BY pair, method, params_hash", args)
        out = []
        for t in cur:
            r = dict(zip(COLUMNS, t))
            for c in JSON_COLUMNS:
                r[c] = _loads(r[c]) or {}
            out.append(r)
        return out

    def count(self) -> int:
        return self.db.execute("SELECT COUNT(*) FROM runs").fetchone()[0]


class _Transaction:
    """BEGIN IMMEDIATE ... COMMIT, rolled back on any exception."""

    def __init__(self, db: sqlite3.Connection):
        self.db = db

    def __enter__(self):
        self.db.execute("BEGIN IMMEDIATE")
        return self.db

    def __exit__(self, exc_type, exc, tb):
        self.db.execute("ROLLBACK" if exc_type else "COMMIT")
        return False


def store_path(output_dir: str | Path) -> Path:
    """The store of a sweep whose output folder is ``output_dir``."""
    return Path(output_dir) / "sweep.sqlite"


def open_store(db_or_folder: str | Path) -> Store:
    """Open an existing store given its file or its sweep output folder (InputError if absent)."""
    from bsi_icp.errors import InputError

    p = Path(db_or_folder)
    if p.is_dir():
        p = store_path(p)
    if not p.is_file():
        raise InputError(f"{p}: no results store here; give the sweep's .sqlite file or its output folder")
    return Store(p, create=False)


def flatten(row: dict) -> dict:
    """One flat dict per run for tables and exports: base columns, ``params.*``,
    ``metrics.*``, ``timings.*``; non-scalar parameter values as JSON text."""
    out = {c: row[c] for c in COLUMNS if c not in JSON_COLUMNS}
    for k, v in sorted(row["params"].items()):
        out[f"params.{k}"] = v if isinstance(v, (int, float, str, bool)) or v is None else json.dumps(v)
    for k, v in sorted(row["metrics"].items()):
        out[f"metrics.{k}"] = v
    for k, v in sorted(row["timings"].items()):
        out[f"timings.{k}"] = v
    return out
