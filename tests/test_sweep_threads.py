"""A sweep's concurrent runs share the cores: workers × threads per run ≤ cores."""

import json
import os
import subprocess
import sys

from bsi_icp.sweep import runner


def test_threads_per_run_keeps_the_product_within_the_cores(monkeypatch):
    monkeypatch.setattr(runner, "cores", lambda: 8)
    assert [runner.threads_per_run(w) for w in (1, 2, 3, 8, 16)] == [8, 4, 2, 1, 1]
    for w in range(1, 9):
        assert w * runner.threads_per_run(w) <= 8


def test_thread_env_caps_every_pool_and_keeps_what_the_user_set(monkeypatch):
    for k in runner.THREAD_VARS:
        monkeypatch.delenv(k, raising=False)
    monkeypatch.setenv("MKL_NUM_THREADS", "3")
    env = runner.thread_env(2)
    assert env == {k: "2" for k in runner.THREAD_VARS if k != "MKL_NUM_THREADS"}
    assert runner.thread_env(None) == {}


def test_a_run_process_sees_the_cap(monkeypatch):
    for k in runner.THREAD_VARS:
        monkeypatch.delenv(k, raising=False)
    env = dict(os.environ, **runner.thread_env(1))
    code = "import json, numba; print(json.dumps(numba.config.NUMBA_NUM_THREADS))"
    out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    assert json.loads(out.stdout) == 1
