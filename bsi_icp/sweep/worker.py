"""One run, in its own process: ``python -m bsi_icp.sweep.worker`` reads a job (JSON) on
stdin and writes one JSON line, the run's store row, on stdout.

The run's outputs are written into the job's temporary folder, which is then renamed to the
run's final folder in one ``os.rename`` (atomic on one filesystem): a final folder is always
complete, with ``run.json`` (the row) written last inside it. Anything the method prints goes
to stderr, so stdout carries only the row.

The process asks Linux to SIGKILL it when its parent dies (``PR_SET_PDEATHSIG``), so a
killed sweep leaves no run behind that could rename a folder after a restart.
"""

from __future__ import annotations

import ctypes
import json
import os
import shutil
import signal
import socket
import sys
import time
import traceback
from pathlib import Path

import numpy as np

PARENT_ENV = "BSI_ICP_SWEEP_PARENT"


def die_with_parent() -> None:
    """SIGKILL this process when its parent exits (Linux); exit now if it already has."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(1, signal.SIGKILL, 0, 0, 0)  # 1 = PR_SET_PDEATHSIG
    except (OSError, AttributeError):
        return
    parent = os.environ.get(PARENT_ENV)
    if parent and os.getppid() != int(parent):
        os._exit(1)


def base_row(job: dict) -> dict:
    keys = ("run_key", "pair", "source", "target", "ground_truth", "landmarks", "method", "kind", "params",
            "params_hash", "seed")
    row = {k: job.get(k) for k in keys}
    row.pop("landmarks")
    row.update(version=job.get("version"), host=socket.gethostname())
    return row


def _jsonable(d: dict) -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, (bool, int, float, str)) or v is None:
            out[str(k)] = v
    return out


def run(job: dict) -> dict:
    """Execute one job and return its row; outputs land in ``out_root/out_rel`` atomically."""
    from bsi_icp.sweep.methods import kind_of, resolve

    t0 = time.time()
    row = base_row(job)
    row["started_at"] = t0
    tmp = Path(job["tmp_dir"])
    final = Path(job["out_root"]) / job["out_rel"]
    try:
        kind = kind_of(job["kind"])
        fn = resolve(kind.run)
        out = fn(job["source"], job["target"], dict(job["params"]), job["ground_truth"], job["landmarks"],
                 job["seed"])
        tmp.mkdir(parents=True, exist_ok=False)
        deformed = out.save(tmp)
        per = {k: np.asarray(v) for k, v in out.per_element.items()}
        np.savez(tmp / "per_element.npz", element=np.array(out.element), **per)
        if out.history and not (tmp / "history.json").exists():
            (tmp / "history.json").write_text(json.dumps(out.history, default=str))
        row.update(status="ok", error=None, element=out.element, metrics=_jsonable(out.metrics),
                   timings=_jsonable(out.timings), output_dir=job["out_rel"])
        row["deformed"] = deformed  # not a store column; run.json keeps it for the report
        row["finished_at"] = time.time()
        row["wall_s"] = row["finished_at"] - t0
        (tmp / "run.json").write_text(json.dumps(row, default=str))
        final.parent.mkdir(parents=True, exist_ok=True)
        try:
            os.rename(tmp, final)
        except OSError:
            # the run finished before (a previous sweep renamed it, then died before recording): keep that one
            shutil.rmtree(tmp, ignore_errors=True)
            row = json.loads((final / "run.json").read_text())
    except BaseException as e:  # a run's failure is data, the sweep goes on
        shutil.rmtree(tmp, ignore_errors=True)
        tb = traceback.format_exc(limit=8)
        row.update(status="error", error=f"{type(e).__name__}: {e}\n{tb}"[-4000:], element=None, metrics={},
                   timings={}, output_dir=None, finished_at=time.time())
        row["wall_s"] = row["finished_at"] - t0
    return row


def main() -> None:
    die_with_parent()
    job = json.loads(sys.stdin.read())
    result_fd = os.dup(1)
    os.dup2(2, 1)  # whatever the method prints must not corrupt the row on stdout
    row = run(job)
    os.write(result_fd, (json.dumps(row, default=str) + "\n").encode())
    os.close(result_fd)


if __name__ == "__main__":
    main()
