"""End to end on a small generated pair: guarantees recomputed from the written files."""

import json

import meshio
import numpy as np
import pytest

from bsi_icp import metrics
from bsi_icp.mesh.io import save_surface
from bsi_icp.mesh.shapes import demo_pair
from bsi_icp.registration.api import register

FAST = {"align": "none", "cage": "enclosing", "cage_tets": 400, "iterations": 8, "rounds": 2, "k_max": 1.3, "delta": 0.1,
        "hks_eigenpairs": 20, "hks_times": 8, "solver": "clarabel"}


@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    SV, SF, TV, TF = demo_pair(seed=1, subdivisions=3)
    save_surface(d / "s.ply", SV, SF)
    save_surface(d / "t.ply", TV, TF)
    return d / "s.ply", d / "t.ply"


@pytest.fixture(scope="module")
def bsi_run(pair, tmp_path_factory):
    out = tmp_path_factory.mktemp("bsi")
    res = register(*pair, dict(FAST, method="bsi"), ground_truth="same-connectivity")
    res.save(out)
    return res, out


def test_bsi_guarantees_hold_on_written_cage(bsi_run):
    res, out = bsi_run
    rest = meshio.read(out / "cage_rest.vtu")
    dfm = meshio.read(out / "cage_deformed.vtu")
    T = rest.cells_dict["tetra"]
    np.testing.assert_array_equal(T, dfm.cells_dict["tetra"])
    from bsi_icp.mesh.tetmesh import TetMesh

    mesh = TetMesh(rest.points, T)
    A = mesh.jacobians(dfm.points)
    m = json.loads((out / "metrics.json").read_text())
    per = metrics.tet_distortion(A, m["scale"])
    assert per["flipped"].sum() == 0
    assert per["scaled_isometric"].max() <= FAST["k_max"] * (1 + 1e-6)
    assert m["flipped"] == 0


def test_bsi_improves_ground_truth_error(bsi_run):
    res, _ = bsi_run
    assert res.metrics["gt_mean"] < 0.6 * res.metrics["gt_initial_mean"]
    assert len(res.history) >= 2
    ks = [h["k"] for h in res.history]
    assert ks[0] == pytest.approx(1.0 + FAST["delta"]) and all(b >= a for a, b in zip(ks, ks[1:]))
    assert ks[-1] <= FAST["k_max"]


def test_same_seed_same_output(pair, bsi_run, tmp_path):
    res, out = bsi_run
    res2 = register(*pair, dict(FAST, method="bsi"), ground_truth="same-connectivity")
    np.testing.assert_array_equal(res.deformed_V, res2.deformed_V)
    np.testing.assert_array_equal(res.cage_U, res2.cage_U)


def test_baseline_runs_and_reports_same_metrics(pair):
    res = register(*pair, dict(FAST, method="baseline"), ground_truth="same-connectivity")
    for key in ("gt_mean", "fit_rms", "scaled_isometric_max", "flipped", "surface_folds", "coverage", "surface_normals_reversed"):
        assert key in res.metrics
    assert res.metrics["gt_mean"] < res.metrics["gt_initial_mean"]


def test_reused_cage_file_gives_the_same_output(pair, tmp_path):
    """fTetWild (the interior cage) is not deterministic; a saved cage makes a run repeatable."""
    # one level: a refined interior cage passes the kernels' threading threshold, where sums
    # are not reproducible to the last bit
    cfg = dict(FAST, method="bsi", cage="interior", align="similarity", solver="active", extrapolate=True,
               cage_levels=1)
    first = register(*pair, cfg)
    first.save(tmp_path / "a")
    again = [register(*pair, dict(cfg, cage_file=str(tmp_path / "a" / "cage_source.vtu"))) for _ in range(2)]
    np.testing.assert_allclose(again[0].cage_V, first.cage_V, atol=1e-9)
    np.testing.assert_array_equal(again[0].cage_T, first.cage_T)
    np.testing.assert_array_equal(again[0].deformed_V, again[1].deformed_V)
    np.testing.assert_array_equal(again[0].cage_U, again[1].cage_U)


def test_auto_cage_is_solid_for_a_watertight_source_and_enclosing_for_an_open_one(pair):
    from bsi_icp.mesh.embedding import locate
    from bsi_icp.mesh.io import load_surface
    from bsi_icp.registration.api import _build_cage
    from bsi_icp.registration.config import RegistrationConfig

    S = load_surface(pair[0])
    cfg = RegistrationConfig(cage="auto", cage_tets=300)
    CV, CT, kind = _build_cage(S.V, S.F, cfg)
    assert kind == "solid" and len(CT) > 0
    assert (locate(CV, CT, S.V)[0] >= 0).all()   # every vertex in a tet
    keep = S.V[S.F].mean(axis=1)[:, 2] < np.median(S.V[:, 2])  # drop the top half: open
    _, _, kind = _build_cage(S.V, S.F[keep], cfg)
    assert kind == "enclosing"


def test_ctrl_c_writes_the_last_completed_iteration_and_exits_130(pair, tmp_path, interrupt_call, capsys):
    import yaml

    import bsi_icp.registration.icp as icp
    from bsi_icp.cli import main

    cfg = dict(FAST, method="bsi", cage_levels=1)   # one cage: the reference's 2 iterations run on it too
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    ref = register(*pair, dict(cfg, iterations=2), ground_truth="same-connectivity")   # 2 iterations, uninterrupted
    interrupt_call(icp, "algorithm2", 2)   # the third deformation step
    with pytest.raises(SystemExit) as exc:
        main(["register", str(pair[0]), str(pair[1]), "--config", str(tmp_path / "c.yaml"),
              "-o", str(tmp_path / "out"), "-q"])
    assert exc.value.code == 130
    assert "interrupted during ICP iteration 3: the outputs are those of iteration 2 of 8" in capsys.readouterr().err
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["interrupted_at"] == 2 and m["iterations"] == 2 and len(json.loads((tmp_path / "out" / "history.json")
                                                                             .read_text())) == 2
    # what was written is the second iteration's map, with its guarantees
    U = meshio.read(tmp_path / "out" / "cage_deformed.vtu").points
    assert np.allclose(U, ref.cage_U, atol=1e-9)
    assert m["flipped"] == 0 and m["scaled_isometric_max"] <= m["k_final"] * (1 + 1e-6) and m["k_final"] == pytest.approx(1.2)


def test_a_failed_step_writes_the_last_completed_iteration_and_exits_1(pair, tmp_path, monkeypatch, capsys):
    """A step neither solver solves (SolverError) in iteration 3: the CLI writes iteration 2's
    certified map, says why on stderr and exits with code 1; in Python the error propagates
    unless ``keep_on_interrupt``."""
    import yaml

    import bsi_icp.registration.icp as icp
    from bsi_icp.cli import main
    from bsi_icp.errors import SolverError

    real, calls = icp.algorithm2, []

    def failing(*a, **k):
        calls.append(1)
        if len(calls) == 3:
            raise SolverError("clarabel did not solve the step problem: status NumericalError")
        return real(*a, **k)

    monkeypatch.setattr(icp, "algorithm2", failing)
    cfg = dict(FAST, method="bsi", cage_levels=1)
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    with pytest.raises(SystemExit) as exc:
        main(["register", str(pair[0]), str(pair[1]), "--config", str(tmp_path / "c.yaml"),
              "-o", str(tmp_path / "out"), "-q"])
    assert exc.value.code == 1
    err = capsys.readouterr().err
    assert "the step solver failed in ICP iteration 3 (clarabel did not solve" in err and "of iteration 2 of 8" in err
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["interrupted_at"] == 2 and m["iterations"] == 2 and "NumericalError" in m["solver_failure"]
    assert m["certified"] and m["flipped"] == 0
    calls.clear()
    with pytest.raises(SolverError):
        register(*pair, cfg)


def test_ctrl_c_propagates_without_keep_or_before_the_first_iteration(pair, interrupt_call):
    import bsi_icp.registration.icp as icp

    interrupt_call(icp, "algorithm2", 1)
    with pytest.raises(KeyboardInterrupt):
        register(*pair, dict(FAST, method="bsi"))
    interrupt_call(icp, "algorithm2", 0)
    with pytest.raises(KeyboardInterrupt):
        register(*pair, dict(FAST, method="bsi"), keep_on_interrupt=True)


def test_coarse_to_fine_ends_on_the_refined_cage_within_the_bound(pair, tmp_path):
    """cage_levels 2: the first iterations run on the parent cells of the enclosing grid cage,
    the last ones on the cage itself; the written result is the fine cage, and its guarantee
    is recomputed from the files."""
    cfg = dict(FAST, method="bsi", cage_levels=2, cage_tets=800, fine_iterations=3)
    res = register(*pair, cfg, ground_truth="same-connectivity")
    res.save(tmp_path)
    m = res.metrics
    assert m["coarse_cage_tets"] < m["cage_tets"] / 3 and m["iterations"] == FAST["iterations"]
    rest, dfm = meshio.read(tmp_path / "cage_rest.vtu"), meshio.read(tmp_path / "cage_deformed.vtu")
    from bsi_icp.mesh.tetmesh import TetMesh

    A = TetMesh(rest.points, rest.cells_dict["tetra"]).jacobians(dfm.points)
    per = metrics.tet_distortion(A, json.loads((tmp_path / "metrics.json").read_text())["scale"])
    assert per["flipped"].sum() == 0
    assert per["scaled_isometric"].max() <= cfg["k_max"] * (1 + 1e-6)
    assert m["gt_mean"] < 0.6 * m["gt_initial_mean"]


def test_the_stopping_test_ends_each_cages_iterations(pair):
    """k reaches k_max = 1.3 at iteration 2. A tolerance of 1 counts every iteration after that
    as flat: with patience 1, one cage stops after iteration 2, and with patience 2 after
    iteration 3; with two cages the coarse one stops after iteration 2 too, of the 6 it may
    run, and the fine one, by ``fine_tolerance`` 1, after its second (the first that has one
    before it)."""
    cfg = dict(FAST, method="bsi", iterations=12, tolerance=1.0, patience=1)
    one = register(*pair, dict(cfg, cage_levels=1)).metrics
    two = register(*pair, dict(cfg, cage_levels=2, fine_iterations=6, fine_tolerance=1.0)).metrics
    assert one["iterations"] == 3
    assert register(*pair, dict(cfg, cage_levels=1, patience=2)).metrics["iterations"] == 4
    assert two["iterations"] == 3 + 2 and two["coarse_cage_tets"] is not None
    tight = register(*pair, dict(cfg, cage_levels=1, tolerance=0.0, iterations=6)).metrics
    assert tight["iterations"] > 3   # the distance still falls after k reaches k_max


def test_the_fine_cage_runs_what_the_coarse_cage_leaves_of_the_budget(pair):
    """The coarse cage stops after iteration 2 (tolerance 1, patience 1) of the 6 it may run;
    the fine cage, whose ``fine_tolerance`` 0 counts an iteration as flat only when the distance
    rises above its least (none does here), then runs the other 5 of the 8, not only its
    ``fine_iterations`` 2; at ``fine_tolerance`` 1 it stops after its second."""
    cfg = dict(FAST, method="bsi", iterations=8, tolerance=1.0, patience=1, cage_levels=2, fine_iterations=2)
    assert register(*pair, dict(cfg, fine_tolerance=0.0)).metrics["iterations"] == 3 + 5
    assert register(*pair, dict(cfg, fine_tolerance=1.0)).metrics["iterations"] == 3 + 2


def test_each_step_stops_at_step_gap(pair, monkeypatch):
    """ICP steps on the structured interior point stop at the configured optimality gap and a
    dual residual of a hundredth of it (the primal residual at the solver's own tolerance):
    fewer interior-point iterations, the same map to the ground truth's first digits, and every
    step still certified; a backend that is not ours keeps its own settings."""
    from bsi_icp.registration.config import RegistrationConfig
    from bsi_icp.registration.estimation import BsiEstimation
    from bsi_icp.sv.solvers import ipm

    settings = BsiEstimation().solver(RegistrationConfig(solver="ipm", step_gap=0.02)).settings
    assert settings.opt_tol == 0.02 and settings.dual_tol == pytest.approx(2e-4) and settings.tol == 1e-8
    assert BsiEstimation().solver(RegistrationConfig(solver="active", step_gap=0.02)).inner.settings.opt_tol == 0.02
    BsiEstimation().solver(RegistrationConfig(solver="clarabel", step_gap=0.02))   # not an ipm field: not passed
    from bsi_icp.registration import estimation

    counts, primal, dual = [], [], []
    solve = ipm.IPMSolver.solve

    def counted(self, problem, warm=None):
        res = solve(self, problem, warm)
        counts[-1] += res.iterations
        primal.append(res.info.residuals[0])
        dual.append(res.info.residuals[1])
        return res

    monkeypatch.setattr(ipm.IPMSolver, "solve", counted)
    out = {}
    for gap, step_dual in ((1e-9, estimation.STEP_DUAL), (1e-2, 1e-6), (1e-2, estimation.STEP_DUAL)):
        counts.append(0)
        monkeypatch.setattr(estimation, "STEP_DUAL", step_dual)   # 1e-6: the dual residual at the solver's 1e-8
        out[gap, step_dual] = register(*pair, dict(FAST, method="bsi", solver="ipm", step_gap=gap),
                                       ground_truth="same-connectivity")
    assert counts[2] < counts[1] < counts[0]   # the gap binds, and at 1e-2 the dual residual too
    assert max(primal) <= 1e-8 and max(dual) > 1e-8   # the primal residual stays where the bounds need it
    assert all(e.get("certified", True) for r in out.values() for e in r.history)
    fast, exact = out[1e-2, estimation.STEP_DUAL], out[1e-9, estimation.STEP_DUAL]
    assert fast.metrics["gt_mean"] == pytest.approx(exact.metrics["gt_mean"], rel=0.02)
    assert fast.metrics["scaled_isometric_max"] <= 1.3 * (1 + 1e-6) and fast.metrics["flipped"] == 0
