"""One call run by a forked child process while the caller goes on (two cores, one task each).

``register`` hands the automatic correspondences (:func:`bsi_icp.mesh.fmap.intrinsic_map`:
two spectra, the fit, ZoomOut and the geodesic test) to a child and builds the target's
closest-point index, the HKS and the similarity alignment meanwhile, none of which needs the
map. The child is forked before the inputs are read (:meth:`Background.start` gives them), so
that its import of pyFM (about a second: scikit-learn, scipy.stats) runs while the caller reads
them.
Threads would not overlap the two sides (both hold the interpreter lock most of the time), and
a fresh interpreter spends as long importing numpy, scipy, open3d and pyFM as the map itself
takes, so the child is forked.

A forked child inherits the caller's thread pools without their threads. The GNU OpenMP
runtime that importing trimesh starts is one: the child's first parallel region
(scikit-learn's, inside pyFM) then waits forever. So the child runs with every pool limited
to one thread (threadpoolctl), which it needs no more than that, and ignores SIGINT (a Ctrl-C
reaches the whole process group; the caller alone handles it and :meth:`Background.close`
ends the child). It sends back one pickled value or the exception it raised. A child that
ends without an answer, or gives none within ``timeout`` seconds, is killed and the same call
runs in the caller, with a warning. The call runs in the caller from the start where fork is
not available, where fewer than two cores are free (``os.sched_getaffinity``, or a budget of 1
in ``OMP_NUM_THREADS``, which a sweep sets for each of its runs) or with
``BSI_ICP_BACKGROUND=0``.
"""

from __future__ import annotations

import multiprocessing
import os
import signal
import warnings
from typing import Any, Callable

ENV = "BSI_ICP_BACKGROUND"


def cores() -> int:
    """The cores this process may run on (its affinity)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:
        return os.cpu_count() or 1


def free_cores() -> int:
    """The cores this process may use: :func:`cores`, capped by ``OMP_NUM_THREADS``."""
    n = cores()
    try:
        n = min(n, int(os.environ.get("OMP_NUM_THREADS", n)))
    except ValueError:
        pass
    return n


def enabled() -> bool:
    """Whether :class:`Background` forks: fork exists, two cores are free and
    ``BSI_ICP_BACKGROUND`` is not 0."""
    return (os.environ.get(ENV, "1") != "0" and "fork" in multiprocessing.get_all_start_methods()
            and free_cores() >= 2)


def _child(inbox, conn, fn, prepare) -> None:
    import threading

    from threadpoolctl import threadpool_limits

    signal.signal(signal.SIGINT, signal.SIG_IGN)   # the caller handles Ctrl-C and ends this process
    got: list = []
    # the arguments are read while ``prepare`` runs, so that the caller's send never waits for it
    reader = threading.Thread(target=lambda: got.append(_receive(inbox)), daemon=True)
    reader.start()
    try:
        with threadpool_limits(limits=1):   # the inherited pools have no threads here (module docstring)
            if prepare is not None:
                prepare()
            reader.join()
            if not got or got[0] is None:   # the caller gave no arguments: nothing to do
                return
            args, kwargs = got[0]
            out = ("ok", fn(*args, **kwargs))
    except Exception as e:   # raised again in the caller
        out = ("error", e)
    conn.send(out)
    conn.close()


def _receive(inbox):
    try:
        return inbox.recv()
    except (EOFError, OSError):
        return None


class Background:
    """``fn`` in a forked child (module docstring), or deferred to :meth:`result` where
    :func:`enabled` is False; ``forked`` says which. The child is forked at once and runs
    ``prepare()`` (e.g. the imports ``fn`` needs) while the caller computes the arguments;
    :meth:`start` hands them over and :meth:`result` waits for the value."""

    def __init__(self, fn: Callable[..., Any], prepare: Callable[[], Any] | None = None, timeout: float = 300.0):
        self._fn, self._call = fn, None
        self._timeout = float(timeout)
        self._proc = self._conn = self._outbox = None
        self._done: tuple | None = None   # (value,) once known
        self.forked = enabled()
        if not self.forked:
            return
        ctx = multiprocessing.get_context("fork")
        self._conn, send = ctx.Pipe(duplex=False)
        inbox, self._outbox = ctx.Pipe(duplex=False)
        with warnings.catch_warnings():   # Python ≥ 3.12 warns on fork beside threads
            warnings.simplefilter("ignore", DeprecationWarning)
            self._proc = ctx.Process(target=_child, args=(inbox, send, fn, prepare), daemon=True)
            self._proc.start()
        send.close()
        inbox.close()

    def start(self, *args, **kwargs) -> "Background":
        """Give the call its arguments (once); returns this job."""
        if self._call is not None:
            raise RuntimeError("Background.start: the arguments were given already")
        self._call = (args, kwargs)
        if self._outbox is not None:
            try:
                self._outbox.send((args, kwargs))
            except (BrokenPipeError, OSError):   # the child has ended: result() says how
                pass
            finally:
                self._outbox.close()
                self._outbox = None
        return self

    def result(self) -> Any:
        """The value (waiting for the child), or the exception it raised, raised here."""
        if self._done is None:
            if self._call is None:
                raise RuntimeError("Background.result: start() was not called")
            fn, (args, kwargs) = self._fn, self._call
            status, value, why = "retry", None, None
            if self._conn is not None:
                try:
                    if self._conn.poll(self._timeout):
                        status, value = self._conn.recv()
                    else:
                        why = f"no answer in {self._timeout:g} s"
                except (EOFError, OSError):
                    why = f"it ended (exit {self._proc.exitcode if self._proc else None})"
                finally:
                    self.close()
            if why is not None:
                warnings.warn(f"background process for {getattr(fn, '__name__', fn)}: {why}; running it here",
                              RuntimeWarning, stacklevel=2)
            if status == "error":
                raise value
            self._done = (fn(*args, **kwargs) if status == "retry" else value,)
        return self._done[0]

    def close(self) -> None:
        """End the child if it still runs and release the pipes; safe to call twice."""
        for name in ("_outbox", "_conn"):
            pipe = getattr(self, name)
            if pipe is not None:
                pipe.close()
                setattr(self, name, None)
        if self._proc is not None:
            if self._proc.is_alive():
                self._proc.kill()
            self._proc.join()
            self._proc = None
