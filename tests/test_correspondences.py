"""registration.correspondences: pairs, HKS weights, rejection, landmarks, the quadratic in U."""

import numpy as np
import open3d as o3d
import pytest

from bsi_icp.errors import ConfigError, InputError
from bsi_icp.mesh.cage import enclosing_cage
from bsi_icp.mesh.embedding import barycentric_embedding
from bsi_icp.mesh.hks import hks_pair
from bsi_icp.registration.correspondences import (CorrespondenceOptions, Landmarks, correspondences, hks_weights,
                                                  load_landmarks, target_index)


def sphere(res=10, scale=(1.5, 1.0, 0.7)):
    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=res)
    return np.asarray(m.vertices) * scale, np.asarray(m.triangles).astype(np.int64)


def test_identical_surfaces_give_zero_distance():
    V, F = sphere()
    c = correspondences(V, F, V, F, target_index(V, F))
    assert c.stats["forward_pairs"] == len(V) and c.stats["backward_pairs"] == len(V)
    assert c.stats["rms_distance"] < 1e-9 and c.energy(V) < 1e-15


def test_quadratic_equals_energy_and_is_linear_in_cage():
    SV, SF = sphere(10)
    TV, TF = sphere(14, scale=(1.6, 0.9, 0.8))
    CV, CT = enclosing_cage(SV, SF, 600)
    W = barycentric_embedding(CV, CT, SV)
    rng = np.random.default_rng(0)
    U = CV + 0.02 * rng.normal(size=CV.shape)
    P = W @ U
    HS, HT = hks_pair(SV, SF, TV, TF, n_times=6, k=30)
    opts = CorrespondenceOptions(reject_distance=None, max_angle=None)
    c = correspondences(P, SF, TV, TF, target_index(TV, TF), HS, HT, opts)
    q = c.quadratic(W)
    assert q.P.shape == (3 * len(CV), 3 * len(CV))
    for U2 in (U, CV + 0.05 * rng.normal(size=CV.shape)):
        assert q.value(U2.ravel()) == pytest.approx(c.energy(W @ U2), rel=1e-9, abs=1e-12)
    # independent evaluation of the backward residual: q' recomputed from scratch
    closest = o3d.t.geometry.RaycastingScene()
    closest.add_triangles(o3d.core.Tensor(P.astype(np.float32)), o3d.core.Tensor(SF.astype(np.uint32)))
    d = closest.compute_distance(o3d.core.Tensor(TV.astype(np.float32))).numpy()
    e_bwd = np.sum(c.bwd_w * d ** 2)
    e_fwd = np.sum(c.fwd_w * np.linalg.norm(P - c.fwd_pts, axis=1) ** 2)
    assert c.energy(P) == pytest.approx(e_bwd + e_fwd, rel=1e-4)
    assert np.all((c.fwd_w > 0) & (c.fwd_w <= 1))


def test_rejection_by_distance_and_angle():
    SV, SF = sphere(10)
    TV, TF = sphere(10)
    TV = TV.copy()
    TV[:5] *= 3.0  # a few far outliers on T
    c = correspondences(SV, SF, TV, TF, target_index(TV, TF),
                        options=CorrespondenceOptions(reject_distance=3.0, max_angle=None))
    assert c.stats["backward_rejected_distance"] >= 5
    assert not np.isin(np.arange(5), c.bwd_tgt).any()
    flipped = correspondences(SV, SF, TV, TF[:, ::-1], target_index(TV, TF[:, ::-1]),
                              options=CorrespondenceOptions(reject_distance=None, max_angle=60))
    assert flipped.stats["forward_pairs"] == 0  # every normal points the other way


def test_hks_weights_formula():
    h = np.array([[0.0, 0.0], [1.0, 0.0], [3.0, 4.0]])
    w = hks_weights(h, np.zeros_like(h))
    np.testing.assert_allclose(w, np.exp(-np.array([0.0, 1.0, 25.0]) / 1.0))


def test_landmarks_file_and_decay(tmp_path):
    SV, SF = sphere(8)
    p = tmp_path / "lm.txt"
    p.write_text("# source target\n0 3\n\n5 0.1 0.2 0.3\n")
    lm = load_landmarks(p, len(SV), SV)
    np.testing.assert_array_equal(lm.source, [0, 5])
    np.testing.assert_allclose(lm.target, [SV[3], [0.1, 0.2, 0.3]])
    np.testing.assert_array_equal(lm.target_vertex, [3, -1])
    opts = CorrespondenceOptions(landmarks=lm, landmark_weight=10.0, landmark_decay=0.5)
    c = correspondences(SV, SF, SV, SF, target_index(SV, SF), options=opts, iteration=2)
    np.testing.assert_allclose(c.lm_w, 2.5)
    assert c.energy(SV) == pytest.approx(2.5 * (np.sum((SV[0] - SV[3]) ** 2) + np.sum((SV[5] - [0.1, 0.2, 0.3]) ** 2)))


def test_trimmed_landmarks_leave_the_far_ones_out_from_their_iteration():
    """Nine landmarks on their own vertex (residual 0.02 ... 0.1) and one 1.0 away: from
    ``landmark_trim_from`` on, the one beyond 2 × the median residual and the floor is left
    out of the pairs and the energy; below the floor it stays."""
    SV, SF = sphere(8)
    src = np.arange(10)
    tgt = SV[src] + np.linspace(0.02, 0.1, 10)[:, None] * [1.0, 0, 0]
    tgt[7] = SV[7] + [0.0, 0.0, 1.0]
    lm = Landmarks(src, tgt, np.full(10, -1))
    idx = target_index(SV, SF)

    def run(iteration, floor=0.0):
        opts = CorrespondenceOptions(landmarks=lm, landmark_trim=2.0, landmark_trim_from=3, landmark_trim_floor=floor)
        return correspondences(SV, SF, SV, SF, idx, options=opts, iteration=iteration)

    before, after = run(2), run(3)
    assert len(before.lm_src) == 10 and "landmarks_trimmed" not in before.stats
    assert 7 not in after.lm_src and len(after.lm_src) == 9 and after.stats["landmarks_trimmed"] == 1
    assert after.stats["landmarks"] == 9
    assert before.energy(SV) - after.energy(SV) == pytest.approx(1.0)   # the far one's ‖s − t‖² with weight 1
    assert len(run(3, floor=1.5).lm_src) == 10
    with pytest.raises(ConfigError, match="landmark_trim"):
        CorrespondenceOptions(landmark_trim=1.0)


def test_landmarks_are_trimmed_from_where_the_schedule_ends():
    """bsi: k = 1 + (n + 1) Δ reaches k_max at n = (k_max − 1) / Δ − 1."""
    from bsi_icp.registration.estimation import schedule_end as _schedule_end
    from bsi_icp.registration.config import RegistrationConfig

    assert _schedule_end(RegistrationConfig()) == 14                      # k_max 2.5, Δ 0.1
    assert _schedule_end(RegistrationConfig(k_max=2.0, delta=0.2)) == 4
    assert _schedule_end(RegistrationConfig(iterations=5)) == 5           # not reached: fold repair's iterations only
    assert _schedule_end(RegistrationConfig(method="baseline")) == 21     # 0.1 / 1.3^n ≤ 5e-4


def test_landmark_weights_scale_each_pair_and_survive_the_trim():
    """Relative landmark weights multiply λ_L decay^n pair by pair, and the trim drops a far
    landmark's weight with it."""
    SV, SF = sphere(8)
    src = np.arange(4)
    tgt = SV[src] + 0.01
    tgt[1] = SV[1] + [0.0, 0.0, 1.0]
    lm = Landmarks(src, tgt, np.full(4, -1), weight=np.array([2.0, 1.0, 0.5, 0.5]))
    idx = target_index(SV, SF)
    c = correspondences(SV, SF, SV, SF, idx, options=CorrespondenceOptions(landmarks=lm, landmark_weight=4.0,
                                                                           landmark_decay=0.5), iteration=1)
    np.testing.assert_allclose(c.lm_w, [4.0, 2.0, 1.0, 1.0])
    t = correspondences(SV, SF, SV, SF, idx, options=CorrespondenceOptions(
        landmarks=lm, landmark_trim=2.0, landmark_trim_from=0), iteration=0)
    np.testing.assert_array_equal(t.lm_src, [0, 2, 3])
    np.testing.assert_allclose(t.lm_w, [2.0, 0.5, 0.5])


def test_automatic_landmarks_are_weighted_by_their_confidence():
    from bsi_icp.mesh.fmap import PointMap
    from bsi_icp.registration.api import _auto_landmarks

    n = 10
    pm = PointMap(target_vertex=np.arange(n), target_point=np.zeros((n, 3)), cycle_error=np.zeros(n),
                  confidence=np.linspace(0.1, 1.0, n), orientation_kept=1.0, seconds=0.0,
                  landmarks=np.array([1, 4, 9]))
    lm = _auto_landmarks(pm)
    np.testing.assert_allclose(lm.weight, pm.confidence[[1, 4, 9]] / pm.confidence[[1, 4, 9]].mean())


@pytest.mark.parametrize("text, msg", [
    ("0 1\n1\n", "lm.txt:2: expected"),
    ("x 1\n", "lm.txt:1: source vertex 'x'"),
    ("0 1\n999 1\n", "lm.txt:2: source vertex 999 is outside"),
    ("0 999\n", "lm.txt:1: target vertex 999 is outside"),
    ("0 1 2 z\n", "lm.txt:1: target point"),
    ("0 1 nan 2\n", "lm.txt:1: target point has NaN"),
    ("# empty\n", "no landmarks"),
])
def test_bad_landmark_lines(tmp_path, text, msg):
    SV, _ = sphere(8)
    p = tmp_path / "lm.txt"
    p.write_text(text)
    with pytest.raises(InputError, match=msg):
        load_landmarks(p, len(SV), SV)
    with pytest.raises(InputError, match="not found"):
        load_landmarks(tmp_path / "none.txt", len(SV), SV)


def test_options_validated():
    with pytest.raises(ConfigError):
        CorrespondenceOptions(forward=False, backward=False)
    with pytest.raises(ConfigError):
        CorrespondenceOptions(max_angle=0)


def test_point_cloud_target():
    SV, SF = sphere(10)
    TV, _ = sphere(16)
    c = correspondences(SV, SF, TV, None, target_index(TV, None))
    assert c.stats["forward_pairs"] > 0.9 * len(SV)
    np.testing.assert_array_equal(c.bwd_bary.shape, (c.stats["backward_pairs"], 3))


@pytest.mark.parametrize("cloud", [False, True])
def test_the_last_matching_as_hints_gives_the_same_pairs(cloud):
    """``previous`` only starts the searches: the pairs, weights and distances of a moved
    source are those of a matching without it (a point-cloud target has no faces to hint)."""
    SV, SF = sphere(12)
    TV, TF = sphere(16, scale=(1.6, 0.9, 0.8))
    TF = None if cloud else TF
    scene = target_index(TV, TF)
    c0 = correspondences(SV, SF, TV, TF, scene)
    assert (c0.fwd_face is None) == cloud and len(c0.bwd_face) == len(TV)
    moved = SV * 1.05 + 0.01
    cold = correspondences(moved, SF, TV, TF, scene)
    warm = correspondences(moved, SF, TV, TF, scene, previous=c0)
    for name in ("fwd_src", "fwd_pts", "fwd_w", "bwd_tgt", "bwd_pts", "bwd_w"):
        np.testing.assert_array_equal(getattr(warm, name), getattr(cold, name), err_msg=name)
    np.testing.assert_allclose(np.einsum("bk,bkd->bd", warm.bwd_bary, moved[warm.bwd_corners]),
                               np.einsum("bk,bkd->bd", cold.bwd_bary, moved[cold.bwd_corners]), atol=1e-12)
    assert warm.stats["mean_distance"] == cold.stats["mean_distance"]
