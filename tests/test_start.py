"""The start of a registration: alignment hypotheses ranked by a short bounded run, and the
automatic correspondences of an intrinsic functional map (registration.hypotheses, mesh.fmap)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bsi_icp.mesh import fmap, shapes
from bsi_icp.registration import align as align_mod, hypotheses
from bsi_icp.sv.polar import closest_rotation

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"


def _random_similarity(rng):
    R = closest_rotation(rng.normal(size=(1, 3, 3)))[0]
    if np.linalg.det(R) < 0:
        R = -R
    M = np.eye(4)
    M[:3, :3] = rng.uniform(0.6, 1.6) * R
    M[:3, 3] = rng.normal(size=3)
    return M


@pytest.mark.skipif(not (DATA / "human").exists(), reason="shared data absent")
def test_a_random_similarity_of_a_shared_mesh_is_recovered():
    import trimesh

    m = trimesh.load(DATA / "human" / "test_source.obj", process=False)
    V, F = np.asarray(m.vertices), np.asarray(m.faces)
    rng = np.random.default_rng(3)
    for _ in range(3):
        M = _random_similarity(rng)
        TV = V @ M[:3, :3].T + M[:3, 3]
        al = align_mod.align(V, F, TV, F)
        err = np.linalg.norm(al.apply(V) - TV, axis=1).max() / np.linalg.norm(np.ptp(TV, axis=0))
        assert err < 1e-3, err
        assert abs(al.scale / np.cbrt(np.linalg.det(M[:3, :3])) - 1) < 1e-3


def test_the_matches_similarity_ignores_wrong_matches():
    rng = np.random.default_rng(0)
    X = rng.normal(size=(200, 3))
    M = _random_similarity(rng)
    Y = X @ M[:3, :3].T + M[:3, 3]
    Y[:30] = rng.normal(size=(30, 3)) * 3   # 15 % wrong
    got = hypotheses.matches_similarity(X, Y)
    assert np.abs(got - M).max() < 1e-8
    s = np.cbrt(np.linalg.det(M[:3, :3]))
    assert np.abs(hypotheses.matches_similarity(X, Y, scale=s) - M).max() < 1e-8   # the scale given


def test_ranking_runs_duplicates_once_and_reports_the_margin():
    calls = []

    def short_run(Mh):
        calls.append(Mh)
        return lambda n: 1.0 + abs(Mh[0, 3])   # lower for the smaller x shift

    A = np.eye(4)
    B = np.eye(4)
    B[0, 3] = 0.001                 # the same start as A
    C = np.eye(4)
    C[0, 3] = 0.5
    r = hypotheses.rank([hypotheses.Hypothesis("identity", A), hypotheses.Hypothesis("similarity", B),
                         hypotheses.Hypothesis("matches", C)], short_run, diag=1.0)
    assert len(calls) == 2 and r.best.name == "identity" and r.tried[1].same_as == "identity"
    assert r.margin == pytest.approx(1.5 / 1.0 - 1.0)
    s = r.summary()
    assert s["chosen"] == "identity" and [t["name"] for t in s["tried"]] == ["identity", "similarity", "matches"]


@pytest.mark.slow
@pytest.mark.skipif(not (DATA / "camel").exists(), reason="shared data absent")
def test_two_frames_in_one_frame_start_from_the_identity():
    """Two frames of one gallop share a coordinate frame; the similarity fit turns the camel
    upside down, and the short bounded runs choose the identity instead."""
    from bsi_icp.registration.api import register

    res = register(DATA / "camel" / "camel-gallop-01.off", DATA / "camel" / "camel-gallop-03.off",
                   {"iterations": 2, "cage_levels": 1, "cage_tets": 2000, "fold_repair": 0})
    hyp = res.metrics["alignment_hypotheses"]
    assert hyp["chosen"] == "identity", hyp
    sim = next(t for t in hyp["tried"] if t["name"] == "similarity")
    assert sim["same_as"] is None and sim["score"] > hyp["tried"][0]["score"]   # a distinct, worse start
    assert np.allclose(res.alignment, np.eye(4), atol=1e-9)


def _knobbed_blob(seed=0, subdivisions=4):
    """A blob with two knobs of different sizes, which breaks its end-to-end symmetry."""
    V, F = shapes.blob(subdivisions=subdivisions, seed=seed)
    c = V.mean(axis=0)
    for centre, size in (((1.0, 0.5, 0.0), 0.5), ((-0.4, 0.0, 0.45), 0.25)):
        w = np.exp(-np.sum((V - np.array(centre)) ** 2, axis=1) / 0.08)
        V = V + size * w[:, None] * (V - c) / np.linalg.norm(V - c, axis=1, keepdims=True)
    return V, F


def _shuffled_bent_blob(seed=0):
    V, F = _knobbed_blob(seed)
    W = shapes.bend(V, curvature=0.6, twist=0.5)     # near-isometric: bending and twisting
    perm = np.random.default_rng(seed).permutation(len(V))
    inv = np.argsort(perm)
    return V, F, W[perm], inv[F], inv    # target vertex inv[i] is source vertex i


def test_intrinsic_map_finds_a_bent_copy_in_shuffled_order():
    V, F, TV, TF, truth = _shuffled_bent_blob()
    pm = fmap.intrinsic_map(V, F, TV, TF, vertices=1500)
    diag = np.linalg.norm(np.ptp(TV, axis=0))
    err = np.linalg.norm(pm.target_point - TV[truth], axis=1) / diag
    assert pm.confidence.shape == (len(V),) and np.all((pm.confidence >= 0) & (pm.confidence <= 1))
    assert pm.orientation_kept > 0.5 and len(pm.landmarks) >= 20
    lm_err = err[pm.landmarks]
    assert np.median(lm_err) < 0.05 and np.mean(lm_err > 0.1) < 0.02
    conf = pm.confidence >= 0.5
    assert np.mean(err[conf] > 0.1) <= np.mean(err > 0.1) + 1e-12   # confidence does not pick the wrong ones


def test_geodesic_consistency_drops_a_group_matched_to_the_wrong_place():
    """Anchors of one end of the blob matched to the other end disagree with the rest."""
    V, F = _knobbed_blob(1, subdivisions=3)
    f = np.arange(len(V))
    end = V[:, 0] > 1.2
    other = np.flatnonzero(V[:, 0] < -1.2)
    from scipy.spatial import cKDTree

    f[end] = other[cKDTree(V[other] * [-1, 1, 1]).query(V[end])[1]]   # mirrored onto the far end
    anchors, iota = fmap.geodesic_consistency((V, F), (V, F), f, 120)
    assert not np.any(end[anchors])                       # none of the wrong ones kept
    assert np.mean(~end[anchors]) == 1.0 and len(anchors) > 0.6 * np.sum(~end[fmap.farthest_points(V, 120)])
    assert iota[end].mean() > 5 * iota[~end].mean()


def _partial_pair():
    """S the knobbed blob; T its bent copy without the end x > 0.6 (an open, partial scan)."""
    V, F = _knobbed_blob(0)
    W = shapes.bend(V, curvature=0.6, twist=0.5)
    keep = V[:, 0] < 0.6
    idx = -np.ones(len(V), np.int64)
    idx[keep] = np.arange(keep.sum())
    return V, F, W, keep, W[keep], idx[F[keep[F].all(axis=1)]]


def test_a_partial_target_gets_no_landmark_on_the_missing_part():
    V, F, W, keep, TV, TF = _partial_pair()
    pm = fmap.intrinsic_map(V, F, TV, TF, vertices=1500)
    assert not np.any(~keep[pm.landmarks])     # nothing pulls the missing end onto the scan
    assert pm.confidence.shape == (len(V),)


def test_registration_onto_a_partial_target_keeps_working(tmp_path):
    """register with the defaults (automatic correspondences on) onto the partial scan: no
    automatic landmark is used, so the map is the one without them, certified, and the
    per-vertex distance and confidence are written."""
    from bsi_icp.registration.api import register

    V, F, W, keep, TV, TF = _partial_pair()
    cfg = {"cage_tets": 2000, "cage_levels": 1, "iterations": 6, "align": "none"}
    res = register((V, F), (TV, TF), cfg)
    res.save(tmp_path / "out")
    assert res.metrics["certified"] and res.metrics["auto_correspondences"]["landmarks"] == 0
    off = register((V, F), (TV, TF), dict(cfg, auto_correspondences=False))
    np.testing.assert_array_equal(res.deformed_V, off.deformed_V)
    z = np.load(tmp_path / "out" / "correspondences.npz")
    assert z["vertex_match_distance"].shape == (len(V),) and z["vertex_confidence"].shape == (len(V),)
    assert np.all(z["vertex_confidence"] == 0.0) and len(z["lm_src"]) == 0


def test_close_scores_of_starts_far_apart_are_ambiguous_and_of_nearby_starts_not():
    A = np.eye(4)
    B = np.eye(4)
    B[:3, :3] = [[1, 0, 0], [0, 0, -1], [0, 1, 0]]     # 90° about x
    C = np.eye(4)
    C[0, 3] = 0.1                                       # the same rotation, shifted
    far = hypotheses.rank([hypotheses.Hypothesis("identity", A), hypotheses.Hypothesis("similarity", B)],
                          lambda M: lambda n: 1.0 + 0.01 * M[2, 1], diag=1.0)
    near = hypotheses.rank([hypotheses.Hypothesis("identity", A), hypotheses.Hypothesis("matches", C)],
                           lambda M: lambda n: 1.0 + 0.01 * M[0, 3], diag=1.0)
    assert far.ambiguous and far.summary()["ambiguous"] and far.runner_up_angle == pytest.approx(90.0)
    assert not near.ambiguous and near.margin < 0.1


def test_runs_far_worse_after_the_probe_stop_there():
    B = np.eye(4)
    B[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]     # upside down
    C = np.eye(4)
    C[:3, :3] = [[0, -1, 0], [1, 0, 0], [0, 0, 1]]     # 90° about z: another basin than the identity's
    C[0, 3] = 0.1
    steps = {}

    def short_run(M):
        def advance(n):
            steps.setdefault(M[1, 1], []).append(n)
            # the upside-down start: 3× the others at the probe; the turned one ends best
            return (3.0 if M[1, 1] < 0 else 1.0) - (0.1 * n if M[0, 3] else 0.05 * n)
        return advance

    cands = [hypotheses.Hypothesis("identity", np.eye(4)), hypotheses.Hypothesis("similarity", B),
             hypotheses.Hypothesis("matches", C)]
    r = hypotheses.rank(cands, short_run, diag=1.0, settings=hypotheses.ShortRun(iterations=4, probe=1, prune=2.0))
    assert r.best.name == "matches" and r.tried[1].iterations == 1 and r.tried[0].iterations == 4
    assert steps[-1.0] == [1] and steps[1.0] == [1, 4] and steps[0.0] == [1, 4]   # every probe first
    assert r.margin == pytest.approx((1.0 - 0.2) / (1.0 - 0.4) - 1.0)
    # with a looser prune every run goes on, and the ranking is the same
    r2 = hypotheses.rank(cands, short_run, diag=1.0, settings=hypotheses.ShortRun(iterations=4, probe=1, prune=5.0))
    assert r2.best.name == "matches" and r2.tried[1].iterations == 4


def _turned(degrees: float, shift: float = 0.0) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    M = np.eye(4)
    M[:3, :3] = Rotation.from_euler("z", degrees, degrees=True).as_matrix()
    M[0, 3] = shift
    return M


@pytest.mark.parametrize("degrees, both_go_on", [(10.0, False), (29.0, False), (31.0, True), (90.0, True)])
def test_only_the_lowest_start_of_a_basin_goes_on_after_the_probe(degrees, both_go_on):
    """Two fitted starts within 2× at the probe: nearer than ``basin`` (30°) in rotation, only the
    lower one's run goes on (alone, so it stops there and is chosen), even where the other would
    end lower; farther apart, both go on and the lower final score wins."""
    steps = []

    def short_run(M):
        def advance(n):
            steps.append((round(float(M[0, 3]), 3), n))
            # the shifted start: higher at the probe, lower after 4 iterations
            return 1.2 - 0.2 * n if M[0, 3] else 1.0 - 0.05 * n
        return advance

    cands = [hypotheses.Hypothesis("similarity", np.eye(4)), hypotheses.Hypothesis("matches", _turned(degrees, 0.1))]
    settings = hypotheses.ShortRun(iterations=4, probe=1, prune=2.0)
    r = hypotheses.rank(cands, short_run, diag=1.0, settings=settings)
    if both_go_on:
        assert r.best.name == "matches" and [h.iterations for h in r.tried] == [4, 4]
        assert steps == [(0.0, 1), (0.1, 1), (0.0, 4), (0.1, 4)]
    else:
        assert r.best.name == "similarity" and [h.iterations for h in r.tried] == [1, 1]
        assert steps == [(0.0, 1), (0.1, 1)] and r.margin == pytest.approx(1.0 / 0.95 - 1.0)
    assert r.runner_up_angle == pytest.approx(degrees)
    # the identity, fitted to nothing, is not stopped by the basin rule, nor does it stop another
    steps.clear()
    prior = [hypotheses.Hypothesis("identity", np.eye(4), prior=True), cands[1]]
    r = hypotheses.rank(prior, short_run, diag=1.0, settings=settings)
    assert r.best.name == "matches" and [h.iterations for h in r.tried] == [4, 4]
    # ... nor is it stopped where it scores higher at the probe than a fitted start beside it
    prior = [hypotheses.Hypothesis("identity", _turned(0.0, 0.1), prior=True),
             hypotheses.Hypothesis("matches", _turned(degrees))]
    r = hypotheses.rank(prior, short_run, diag=1.0, settings=settings)
    assert r.best.name == "identity" and [h.iterations for h in r.tried] == [4, 4]


def test_a_lone_survivor_of_the_probe_is_not_run_on():
    B = np.eye(4)
    B[:3, :3] = [[1, 0, 0], [0, -1, 0], [0, 0, -1]]     # upside down
    steps = []

    def short_run(M):
        def advance(n):
            steps.append((M[1, 1], n))
            return (3.0 if M[1, 1] < 0 else 1.0) / n
        return advance

    cands = [hypotheses.Hypothesis("identity", np.eye(4)), hypotheses.Hypothesis("similarity", B)]
    r = hypotheses.rank(cands, short_run, diag=1.0, settings=hypotheses.ShortRun(iterations=4, probe=1, prune=2.0))
    assert r.best.name == "identity" and [h.iterations for h in r.tried] == [1, 1]
    assert steps == [(1.0, 1), (-1.0, 1)] and r.margin == pytest.approx(2.0)


def test_auto_iterations_apply_to_automatic_landmarks_only():
    """With automatic landmarks the loop may run ``auto_iterations``; without them (or with
    them off) ``iterations``. The config written is the one given, so a rerun repeats it."""
    from bsi_icp.registration.api import register

    V, F, TV, TF, _ = _shuffled_bent_blob()
    cfg = {"cage_tets": 2000, "cage_levels": 1, "iterations": 3, "auto_iterations": 5, "align": "none",
           "tolerance": 0.0}
    auto = register((V, F), (TV, TF), cfg)
    assert auto.metrics["auto_correspondences"]["landmarks"] > 0 and auto.metrics["iterations"] == 5
    assert auto.config["iterations"] == 3 and auto.config["auto_iterations"] == 5
    off = register((V, F), (TV, TF), dict(cfg, auto_correspondences=False))
    assert off.metrics["iterations"] == 3


def test_the_cli_iterations_bound_automatic_landmarks_too(tmp_path, capsys):
    """``--iterations N`` is the loop's bound whatever the landmarks, over a config's
    ``auto_iterations``."""
    import json

    import yaml

    from bsi_icp.cli import main
    from bsi_icp.mesh.io import save_surface

    V, F, TV, TF, _ = _shuffled_bent_blob()
    save_surface(tmp_path / "s.ply", V, F)
    save_surface(tmp_path / "t.ply", TV, TF)
    (tmp_path / "c.yaml").write_text(yaml.safe_dump({"cage_tets": 2000, "cage_levels": 1, "iterations": 5,
                                                     "auto_iterations": 6, "align": "none", "tolerance": 0.0}))
    with pytest.raises(SystemExit) as exc:
        main(["register", str(tmp_path / "s.ply"), str(tmp_path / "t.ply"), "--config", str(tmp_path / "c.yaml"),
              "--iterations", "2", "-o", str(tmp_path / "out"), "-q"])
    assert exc.value.code in (0, None)
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["auto_correspondences"]["landmarks"] > 0 and m["iterations"] == 2
    assert yaml.safe_load((tmp_path / "out" / "config.yaml").read_text())["auto_iterations"] == 2
