"""The package's compiled (numba) kernels and the state of their on-disk caches.

Every kernel is ``@njit(cache=True)``: numba keeps its machine code in ``__pycache__`` beside
the source, keyed by the source file's content hash, the argument types and the CPU. A kernel
is found by what it is, not by name: a module of the package whose source contains ``@njit``
is imported and its numba dispatchers listed, so kernels moved between modules stay covered.
Kernels declared ``inline="always"`` are inlined into their callers and have no cache of
their own; they are left out.

``stale()`` names the kernels whose cache index is missing or out of date (a fresh clone, an
edited source, another numba or CPU): their first call compiles. ``compiled()`` counts the
signatures this process compiled rather than loaded from the cache.
"""

from __future__ import annotations

import importlib
import re
import sys
from pathlib import Path

_PACKAGE = Path(__file__).resolve().parent
_DECORATOR = re.compile(r"^\s*@(numba\.)?njit\b", re.MULTILINE)


def kernel_modules() -> list[str]:
    """Dotted names of the package's modules that define numba kernels (by their source text)."""
    names = []
    for path in sorted(_PACKAGE.rglob("*.py")):
        try:
            text = path.read_text(encoding="utf-8")
        except OSError:
            continue
        if _DECORATOR.search(text):
            rel = path.relative_to(_PACKAGE.parent).with_suffix("")
            names.append(".".join(rel.parts))
    return names


def kernels(load: bool = True) -> dict:
    """``{"module.function": dispatcher}`` for the package's cached kernels (not the inlined
    ones). ``load``: import the kernel modules first (else only those already imported)."""
    if load:
        for name in kernel_modules():
            importlib.import_module(name)
    out = {}
    for name, mod in list(sys.modules.items()):
        if mod is None or not (name == "bsi_icp" or name.startswith("bsi_icp.")):
            continue
        for attr, obj in list(vars(mod).items()):
            if not (hasattr(obj, "py_func") and hasattr(obj, "_cache_misses")):
                continue
            if getattr(obj.py_func, "__module__", None) != name:
                continue  # imported from elsewhere: listed under its own module
            if obj.targetoptions.get("inline", "never") == "always":
                continue
            out[f"{name}.{attr}"] = obj
    return out


def stale(load: bool = True) -> list[str]:
    """The kernels whose first call in this process compiles: no valid cache index on disk
    (and not already compiled or loaded here)."""
    out = []
    for name, disp in kernels(load).items():
        if disp.signatures:
            continue
        cache = getattr(disp, "_cache", None)
        index = getattr(cache, "_cache_file", None)
        if index is None:  # caching off for this dispatcher: it always compiles
            out.append(name)
            continue
        try:
            if not index._load_index():
                out.append(name)
        except Exception:  # an unreadable index is rebuilt by numba on the next save
            out.append(name)
    return out


def compiled() -> dict:
    """``{"module.function": signatures compiled in this process}`` (cache misses), for the
    kernels that compiled at least once."""
    return {name: int(sum(d._cache_misses.values())) for name, d in kernels(load=False).items()
            if sum(d._cache_misses.values())}


# Measured by `python -m bsi_icp.warmup` (every kernel from scratch) on the 2-core machine:
# 231 s on a fresh clone at 7e0d16f
COLD_MINUTES = 4

_listening: list = []


def announce_compiling(echo=None) -> None:
    """Before numba compiles the first of the package's kernels in this process (its cache
    missing or stale), say so once through ``echo`` (default: stderr) with a time estimate.
    numba raises its ``numba:compile`` event only for a signature it compiles, not for one it
    loads from the cache, so a warm run says nothing."""
    from numba.core import event

    def say(msg):
        if echo is None:
            print(msg, file=sys.stderr, flush=True)
        else:
            echo(msg)

    class _FirstCompile(event.Listener):
        said = False

        def on_start(self, ev):
            disp = (ev.data or {}).get("dispatcher")
            mod = getattr(getattr(disp, "py_func", None), "__module__", "") or ""
            if self.said or not mod.startswith("bsi_icp"):
                return
            self.said = True
            n, total = len(stale(load=False)), max(len(kernels(load=False)), 1)
            minutes = max(1, round(COLD_MINUTES * max(n, 1) / total))
            say(f"compiling solver kernels (first run): about {minutes} min on 2 cores, once; later runs "
                f"load them from __pycache__ (`make setup` or `python -m bsi_icp.warmup` compiles them ahead)")

        def on_end(self, ev):
            pass

    for old in _listening:  # one listener per process, the latest echo
        event.unregister("numba:compile", old)
    _listening[:] = [_FirstCompile()]
    event.register("numba:compile", _listening[0])
