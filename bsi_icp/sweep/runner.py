"""Run a sweep: every (pair, method, parameters) once, locally or on Dask, one code path.

Execution: :func:`execute_run` supervises one run in a fresh ``python -m
bsi_icp.sweep.worker`` subprocess with the per-run time limit (kill on expiry) and returns
the run's store row. A killable process per run is what makes time limits and crash
isolation work (a segfaulting solver or a runaway run cannot break a pool), so the
executors only decide *where* ``execute_run`` is called:

- local (default): a pool of ``--workers N`` supervising threads in the sweep process;
- Dask: ``--cluster local:N`` starts a ``distributed.LocalCluster`` of N single-thread
  worker processes, ``--scheduler tcp://HOST:PORT`` connects to a running one (workers need
  the package installed and the dataset/output paths on a shared filesystem).

The sweep process is the store's only writer. Restart safety (SIGKILL at any moment):
a lock file stops two sweeps sharing a store; stale temporary folders are removed; a
final folder whose row is missing is recovered from its ``run.json``; a recorded ``ok`` run
whose folder vanished is forgotten and re-run; every recorded run is skipped.
"""

from __future__ import annotations

import concurrent.futures as cf
import fcntl
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Optional

from bsi_icp.version import __version__
from bsi_icp.atomic import output_dir
from bsi_icp.errors import ConfigError, InputError
from bsi_icp.registration.background import cores
from bsi_icp.sweep.config import SweepConfig
from bsi_icp.sweep.plan import RunSpec, plan
from bsi_icp.sweep.store import Store, store_path
from bsi_icp.sweep.worker import PARENT_ENV, base_row

TMP = ".tmp"
_live: set[subprocess.Popen] = set()
_live_lock = threading.Lock()


def execute_run(job: dict) -> dict:
    """Run ``job`` (a RunSpec dict plus ``out_root``, ``time_limit``, ``version``) in a subprocess;
    return its row. Never raises for a failing run: errors and timeouts are rows too."""
    job = dict(job)
    job["tmp_dir"] = str(Path(job["out_root"]) / TMP / f"{job['run_key']}-{uuid.uuid4().hex[:8]}")
    env = dict(os.environ, **{PARENT_ENV: str(os.getpid())}, **thread_env(job.get("threads")))
    t0 = time.time()
    proc = subprocess.Popen([sys.executable, "-m", "bsi_icp.sweep.worker"], stdin=subprocess.PIPE,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env, start_new_session=True)
    with _live_lock:
        _live.add(proc)
    timed_out = False
    try:
        out, err = proc.communicate(json.dumps(job).encode(), timeout=job["time_limit"])
    except subprocess.TimeoutExpired:
        timed_out = True
        _kill(proc)
        out, err = proc.communicate()
    finally:
        with _live_lock:
            _live.discard(proc)
        shutil.rmtree(job["tmp_dir"], ignore_errors=True)
    final = Path(job["out_root"]) / job["out_rel"]
    lines = [ln for ln in out.decode(errors="replace").splitlines() if ln.startswith("{")]
    if lines and not timed_out:
        return json.loads(lines[-1])
    if (final / "run.json").is_file():  # finished just as the clock ran out
        return json.loads((final / "run.json").read_text())
    row = base_row(job)
    tail = err.decode(errors="replace")[-2000:]
    if timed_out:
        row.update(status="timeout", error=f"time limit of {job['time_limit']} s exceeded")
    else:
        row.update(status="error", error=f"worker exited with code {proc.returncode}\n{tail}")
    row.update(element=None, metrics={}, timings={}, output_dir=None, started_at=t0, finished_at=time.time())
    row["wall_s"] = row["finished_at"] - t0
    return row


# the thread pools a run starts: numba's (and the GNU OpenMP runtime MKL PARDISO shares with
# it), OpenBLAS's (CHOLMOD, scipy) and MKL's own
THREAD_VARS = ("NUMBA_NUM_THREADS", "OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def threads_per_run(workers: int) -> int:
    """Threads for each of ``workers`` concurrent runs so that workers × threads ≤ cores."""
    return max(1, cores() // max(1, int(workers)))


def thread_env(threads: Optional[int]) -> dict:
    """The environment that caps a run's thread pools at ``threads`` (None: unchanged). A
    variable the user set is kept."""
    if not threads:
        return {}
    return {k: str(int(threads)) for k in THREAD_VARS if k not in os.environ}


def _kill(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass


def kill_live_runs() -> None:
    """SIGKILL every run this process is supervising (on Ctrl-C or shutdown)."""
    with _live_lock:
        procs = list(_live)
    for p in procs:
        _kill(p)


class LocalExecutor:
    """``workers`` supervising threads; each run is its own subprocess."""

    def __init__(self, workers: int = 1):
        if workers < 1:
            raise ConfigError(f"--workers: need at least 1, got {workers}")
        self.pool = cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="bsi-run")
        self.threads = threads_per_run(workers)   # runs share this machine's cores
        self.description = f"local pool of {workers}"

    def submit(self, fn, arg):
        return self.pool.submit(fn, arg)

    def as_completed(self, futures):
        return cf.as_completed(futures)

    def close(self) -> None:
        self.pool.shutdown(wait=False, cancel_futures=True)


class DaskExecutor:
    """Dask distributed: a LocalCluster of ``n_workers`` (``cluster='local:N'``) or a scheduler address."""

    def __init__(self, scheduler: Optional[str] = None, cluster: Optional[str] = None):
        import logging

        from distributed import Client, LocalCluster

        logging.getLogger("distributed").setLevel(logging.ERROR)
        self.cluster = None
        self.threads = None   # a remote worker's cores are its own business
        if cluster:
            kind, _, n = cluster.partition(":")
            if kind != "local" or not n.isdigit() or int(n) < 1:
                raise ConfigError(f"--cluster: expected local:N (N ≥ 1), got {cluster!r}")
            self.cluster = LocalCluster(n_workers=int(n), threads_per_worker=1, processes=True,
                                        dashboard_address=None, silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
            self.threads = threads_per_run(int(n))
            self.description = f"dask LocalCluster of {n}"
        else:
            try:
                self.client = Client(scheduler, timeout=30)
            except (OSError, TimeoutError) as e:
                raise InputError(f"--scheduler {scheduler}: cannot connect ({e}); check the address") from None
            self.description = f"dask scheduler {scheduler}"

    def submit(self, fn, arg):
        return self.client.submit(fn, arg, pure=False, key=f"bsi-run-{arg['run_key']}-{uuid.uuid4().hex[:6]}")

    def as_completed(self, futures):
        from distributed import as_completed

        return as_completed(futures)

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


class SweepLock:
    """An exclusive ``flock`` on the sweep's lock file; released by the kernel if we die."""

    def __init__(self, path: Path):
        self.path = path
        self.fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(self.fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(self.fd)
            raise InputError(f"{path}: another sweep is running on this output folder; wait for it or stop it") from None

    def release(self) -> None:
        fcntl.flock(self.fd, fcntl.LOCK_UN)
        os.close(self.fd)


def recover(out: Path, store: Store) -> dict:
    """Bring the output folder and the store back in agreement after any interruption.

    Removes temporary folders, records final folders whose row is missing (from their
    ``run.json``), forgets ``ok`` rows whose folder is gone. Returns counts.
    """
    shutil.rmtree(out / TMP, ignore_errors=True)
    known = store.statuses()
    recovered = 0
    for rj in sorted(out.glob("runs/*/*/run.json")):
        try:
            row = json.loads(rj.read_text())
        except (OSError, ValueError):
            continue  # not written by us: run.json is complete before the folder is renamed
        if row.get("run_key") not in known:
            recovered += store.record(row)
    rows = store.rows("WHERE status = 'ok'")
    lost = [r["run_key"] for r in rows if not (out / (r["output_dir"] or "") / "run.json").is_file()]
    store.delete(lost)
    return {"recovered": recovered, "forgotten": len(lost)}


def run_sweep(cfg: SweepConfig, workers: int = 1, scheduler: Optional[str] = None, cluster: Optional[str] = None,
              retry_failed: bool = False, progress: bool = True, output: Optional[Path] = None) -> dict:
    """Run every pending run of ``cfg``; returns counts ``{total, skipped, ok, error, timeout, ...}``."""
    from tqdm import tqdm

    out = Path(output) if output else cfg.output_dir
    runs = plan(cfg)  # before touching anything: config problems surface first
    output_dir(out, "--output (or the config's output_dir)")
    lock = SweepLock(out / "sweep.lock")
    store = Store(store_path(out))
    executor = None
    try:
        store.set_meta("name", cfg.name)
        store.set_meta("config_path", str(cfg.path))
        try:
            store.set_meta("config", Path(cfg.path).read_text())
        except OSError:
            pass
        counts = recover(out, store)
        done = store.statuses()
        pending = [r for r in runs if r.run_key not in done or (retry_failed and done[r.run_key] != "ok")]
        counts.update(total=len(runs), skipped=len(runs) - len(pending), ok=0, error=0, timeout=0)
        if not pending:
            return counts
        executor = DaskExecutor(scheduler, cluster) if (scheduler or cluster) else LocalExecutor(workers)
        threads = executor.threads
        futures = [executor.submit(execute_run, _job(r, out, cfg.time_limit, threads)) for r in pending]
        bar = tqdm(total=len(runs), initial=counts["skipped"], desc=f"sweep {cfg.name}", unit="run",
                   disable=not progress, dynamic_ncols=True)
        try:
            for fut in executor.as_completed(futures):
                row = fut.result()
                store.record(row, replace=retry_failed)
                counts[row["status"]] += 1
                bar.update(1)
                bar.set_postfix(ok=counts["ok"], failed=counts["error"] + counts["timeout"], refresh=False)
        finally:
            bar.close()
        return counts
    finally:
        kill_live_runs()
        if executor is not None:
            executor.close()
        store.close()
        lock.release()


def _job(r: RunSpec, out: Path, time_limit: float, threads: Optional[int] = None) -> dict:
    return {**r.to_dict(), "out_root": str(out), "time_limit": float(time_limit), "version": __version__,
            "threads": threads}
