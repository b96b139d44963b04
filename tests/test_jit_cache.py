"""The compiled kernels are found by what they are, and a compile is announced before it runs."""

import numba
import numpy as np

from bsi_icp import jit_cache


def test_kernels_are_found_in_every_module_that_defines_them():
    mods = jit_cache.kernel_modules()
    assert mods and "bsi_icp.jit_cache" not in mods   # its docstring names @njit; its code has none
    ks = jit_cache.kernels()
    assert ks and all(name.split(".")[0] == "bsi_icp" for name in ks)
    # every module found defines a cached kernel, and every kernel is in a module found
    assert {name.rsplit(".", 1)[0] for name in ks} == set(mods)
    # kernels inlined into their callers have no cache of their own and are not listed
    assert not any(d.targetoptions.get("inline") == "always" for d in ks.values())


def test_a_compile_is_announced_once_and_a_compiled_signature_is_not():
    from bsi_icp.sv.polar import closest_rotation

    closest_rotation(np.eye(3)[None])          # compiled or loaded before listening
    said = []
    jit_cache.announce_compiling(said.append)
    closest_rotation(2 * np.eye(3)[None])      # the same signature: nothing to compile
    assert said == []

    def probe(x):
        return x + 1

    probe.__module__ = "bsi_icp._probe"        # a kernel of the package, never compiled before
    kernel = numba.njit(probe)
    kernel(1), kernel(1.0)
    assert len(said) == 1 and said[0].startswith("compiling solver kernels (first run)")
    assert "min" in said[0]

