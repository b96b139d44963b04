"""registration.background: one call in a forked child, with the caller's fallbacks."""

from __future__ import annotations

import os
import time

import numpy as np
import pytest

from bsi_icp.registration import background
from bsi_icp.registration.background import Background

PARENT = os.getpid()
forks = pytest.mark.skipif(not background.enabled(), reason="fewer than two free cores or no fork")


def _pid_and_sum(a, b=0):
    return os.getpid(), float(np.sum(a) + b)


def _raise_in_any_process(x):
    raise ValueError(f"bad {x}")


def _die_in_the_child(x):
    if os.getpid() != PARENT:
        os._exit(3)
    return x + 1


def _sleep_in_the_child(x):
    if os.getpid() != PARENT:
        time.sleep(60)
    return x * 2


@forks
def test_the_child_returns_the_value_the_caller_would_compute():
    a = np.arange(10.0)
    job = Background(_pid_and_sum).start(a, b=2)
    assert job.forked
    pid, value = job.result()
    assert pid != PARENT and value == 47.0
    assert job.result() == (pid, value)       # asked again: the same answer, no second run


def test_disabled_by_the_environment_the_call_runs_in_the_caller(monkeypatch):
    monkeypatch.setenv(background.ENV, "0")
    job = Background(_pid_and_sum).start(np.ones(3))
    assert not job.forked and job.result() == (PARENT, 3.0)


def test_one_free_thread_in_omp_num_threads_runs_it_in_the_caller(monkeypatch):
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert background.free_cores() == 1 and not background.enabled()


@pytest.mark.parametrize("env", ["1", "0"])
def test_an_exception_of_the_call_is_raised_in_the_caller(monkeypatch, env):
    monkeypatch.setenv(background.ENV, env)
    job = Background(_raise_in_any_process).start(7)
    with pytest.raises(ValueError, match="bad 7"):
        job.result()


@forks
def test_a_child_that_dies_is_replaced_by_the_call_here_with_a_warning():
    job = Background(_die_in_the_child).start(4)
    with pytest.warns(RuntimeWarning, match="ended"):
        assert job.result() == 5


@forks
def test_a_child_that_does_not_answer_in_time_is_killed_and_the_call_runs_here():
    job = Background(_sleep_in_the_child, timeout=0.5).start(4)
    pid = job._proc.pid
    with pytest.warns(RuntimeWarning, match="no answer"):
        assert job.result() == 8
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


@forks
def test_close_ends_a_running_child():
    job = Background(_sleep_in_the_child).start(1)
    pid = job._proc.pid
    os.kill(pid, 0)                 # running
    job.close()
    job.close()                     # twice is fine
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)


@forks
def test_register_gives_the_same_map_with_the_correspondences_forked_or_not(monkeypatch):
    from bsi_icp.mesh import shapes
    from bsi_icp.registration.api import register

    V, F = shapes.blob(3)
    W = shapes.bend(V, curvature=0.6, twist=0.5)
    cfg = {"cage_tets": 1500, "cage_levels": 1, "iterations": 4, "align": "none"}
    runs = []
    for env in ("1", "0"):
        monkeypatch.setenv(background.ENV, env)
        runs.append(register((V, F), (W, F), cfg))
    a, b = runs
    assert a.metrics["auto_correspondences"]["landmarks"] > 0     # the map's landmarks were used
    for m in (a.metrics, b.metrics):
        m["auto_correspondences"].pop("seconds")
    assert a.metrics["auto_correspondences"] == b.metrics["auto_correspondences"]
    np.testing.assert_array_equal(a.deformed_V, b.deformed_V)


def _slow_prepare():
    time.sleep(2.0)


@forks
def test_a_waiting_child_prepares_while_the_caller_computes_the_arguments():
    """The job forks first; ``start`` hands over arguments larger than a pipe's buffer
    without waiting for the child's ``prepare`` (two seconds here)."""
    job = Background(_pid_and_sum, prepare=_slow_prepare)
    assert job.forked
    a = np.ones(200_000)            # 1.6 MB, past the 64 KiB a pipe holds
    t0 = time.perf_counter()
    job.start(a, b=1)
    assert time.perf_counter() - t0 < 1.0
    pid, value = job.result()
    assert pid != PARENT and value == 200_001.0
    with pytest.raises(RuntimeError, match="given already"):
        job.start(a)


def test_a_waiting_call_runs_in_the_caller_where_it_cannot_fork(monkeypatch):
    monkeypatch.setenv(background.ENV, "0")
    job = Background(_pid_and_sum, prepare=_slow_prepare)
    with pytest.raises(RuntimeError, match="start"):
        job.result()
    job.start(np.ones(2))
    assert not job.forked and job.result() == (PARENT, 2.0)


@forks
def test_close_ends_a_child_that_never_got_its_arguments():
    job = Background(_pid_and_sum, prepare=_slow_prepare)
    pid = job._proc.pid
    os.kill(pid, 0)
    job.close()
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)
