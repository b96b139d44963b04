"""Unit-free registration: the same pair in other units (or far from the origin) gives the same
relative results, and the outputs come back in the input's units."""

from pathlib import Path

import numpy as np
import pytest

from bsi_icp.mesh.io import load_surface
from bsi_icp.mesh.shapes import demo_pair
from bsi_icp.registration.api import register

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"  # ../shared/data beside the repo
FAST = {"align": "similarity", "cage": "enclosing", "cage_tets": 300, "iterations": 4, "rounds": 1, "k_max": 1.5,
        "hks_eigenpairs": 20, "hks_times": 8, "solver": "clarabel"}


@pytest.fixture(scope="module")
def runs():
    SV, SF, TV, TF = demo_pair(seed=1, subdivisions=2)
    out = {}
    for scale, offset in ((1.0, 0.0), (1e-3, 0.0), (1e6, 0.0), (1e12, 0.0), (1.0, 1e4)):
        out[scale, offset] = register((SV * scale + offset + 3 * scale, SF), (TV * scale + offset, TF), FAST,
                                      ground_truth="same-connectivity")
    return out


@pytest.mark.parametrize("scale,offset", [(1e-3, 0.0), (1e6, 0.0), (1e12, 0.0), (1.0, 1e4)])
def test_relative_results_do_not_depend_on_units(runs, scale, offset):
    ref, res = runs[1.0, 0.0], runs[scale, offset]
    # an offset of 1e4 on a unit shape keeps 12 of 16 digits: the tolerance is what remains
    tol = 1e-6 if offset == 0 else 1e-4
    for key in ("gt_mean", "gt_max", "fit_rms", "scaled_isometric_max", "scale"):
        assert res.metrics[key] == pytest.approx(ref.metrics[key], rel=tol), key
    assert res.metrics["gt_mean"] < 0.9 * res.metrics["gt_initial_mean"]   # the runs did register
    # outputs in the input's units: the deformed source, cages and alignment scale with the input
    np.testing.assert_allclose((res.deformed_V - offset) / scale, ref.deformed_V, rtol=0, atol=tol * 10)
    np.testing.assert_allclose((res.cage_U - offset) / scale, ref.cage_U, rtol=0, atol=tol * 10)
    np.testing.assert_allclose(res.alignment[:3, :3], ref.alignment[:3, :3], rtol=0, atol=tol)


@pytest.mark.slow
@pytest.mark.skipif(not (DATA / "human").exists(), reason="shared data absent")
def test_human_pair_gt_does_not_depend_on_units():
    """The defaults (the solid cage, built on the unit-free frame) at three scales of the pair."""
    S = load_surface(DATA / "human" / "test_source.obj")
    T = load_surface(DATA / "human" / "test_target.obj")
    gt = {scale: register((S.V * scale, S.F), (T.V * scale, T.F), ground_truth="same-connectivity").metrics["gt_mean"]
          for scale in (1.0, 1e-3, 1e6)}
    print("human pair gt_mean by scale:", gt)
    assert gt[1e-3] == pytest.approx(gt[1.0], rel=1e-6)
    assert gt[1e6] == pytest.approx(gt[1.0], rel=1e-6)
