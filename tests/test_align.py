"""registration.align: recovers a known similarity; brings the real teeth into register."""

from pathlib import Path

import numpy as np
import open3d as o3d
import pytest

from bsi_icp.errors import ConfigError
from bsi_icp.registration.align import align, umeyama
from bsi_icp.sv.polar import closest_rotation

TEETH = Path(__file__).resolve().parents[2] / "shared" / "data" / "teeth"  # ../shared/data beside the repo


def blob(res=20):
    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=res)
    V, F = np.asarray(m.vertices), np.asarray(m.triangles).astype(np.int64)
    x, y, z = V.T
    return np.c_[2 * x, y + 0.3 * x ** 2, 0.6 * z + 0.25 * x * y + 0.1 * y], F


def random_similarity(seed):
    rng = np.random.default_rng(seed)
    R = closest_rotation(rng.normal(size=(1, 3, 3)))[0]
    return float(rng.uniform(0.3, 4.0)), R, rng.normal(scale=5.0, size=3)


def test_umeyama_exact():
    rng = np.random.default_rng(2)
    X = rng.normal(size=(50, 3))
    s, R, t = random_similarity(2)
    s2, R2, t2 = umeyama(X, s * X @ R.T + t)
    assert s2 == pytest.approx(s) and np.allclose(R2, R) and np.allclose(t2, t)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_similarity_recovers_known_transform(seed):
    V, F = blob()
    s, R, t = random_similarity(seed)
    T = s * V @ R.T + t
    al = align(V, F, T, F, "similarity", seed=0)
    assert np.linalg.det(al.rotation) == pytest.approx(1.0)
    assert al.scale == pytest.approx(s, rel=1e-4)
    np.testing.assert_allclose(al.rotation, R, atol=1e-4)
    np.testing.assert_allclose(al.apply(V), T, atol=1e-4 * s)
    assert al.rmse_relative < 1e-5 and al.fitness == 1.0


def test_global_and_none_and_determinism():
    V, F = blob(16)
    s, R, t = random_similarity(7)
    T = s * V @ R.T + t
    g = align(V, F, T, F, "global", seed=3)
    assert g.rmse_relative < 1e-4
    a, b = align(V, F, T, F, "similarity", seed=5), align(V, F, T, F, "similarity", seed=5)
    np.testing.assert_array_equal(a.matrix, b.matrix)
    n = align(V, F, T, F, "none")
    np.testing.assert_array_equal(n.matrix, np.eye(4))
    assert n.rmse > 10 * g.rmse
    with pytest.raises(ConfigError, match="align.method"):
        align(V, F, T, F, "affine")


def test_point_cloud_target():
    V, F = blob()
    s, R, t = random_similarity(4)
    al = align(V, F, s * V @ R.T + t, None, "similarity")
    assert al.rmse_relative < 1e-5


@pytest.mark.skipif(not TEETH.exists(), reason="shared data absent")
@pytest.mark.parametrize("a, b", [("a10", "a13"), ("j01", "j02"), ("x03", "x04"),
                                  ("a13", "a10"), ("j02", "j01"), ("x04", "x03")])
def test_teeth_come_into_register(a, b):
    from bsi_icp.mesh.io import load_surface

    S, T = load_surface(TEETH / f"{a}.off"), load_surface(TEETH / f"{b}.off")
    before = align(S.V, S.F, T.V, T.F, "none")
    al = align(S.V, S.F, T.V, T.F, "similarity", seed=0)
    # different specimens: a similarity cannot fit exactly, but it brings them within a few percent
    assert al.rmse_relative < 0.06 and before.rmse_relative > 0.4
    assert np.linalg.det(al.rotation) == pytest.approx(1.0)


@pytest.mark.skipif(not TEETH.exists(), reason="shared data absent")
def test_tooth_against_its_own_random_similarity():
    from bsi_icp.mesh.io import load_surface

    S = load_surface(TEETH / "j01.off")
    s, R, t = random_similarity(11)
    al = align(S.V, S.F, s * S.V @ R.T + t, S.F, "similarity")
    np.testing.assert_allclose(al.rotation, R, atol=1e-4)
    assert al.scale == pytest.approx(s, rel=1e-4)


def test_batched_similarity_icp_is_each_start_run_alone_with_brute_force_neighbours():
    """All starts at once give each start's own run; its nearest points (both directions, the
    backward ones found through M⁻¹) are the brute-force nearest ones."""
    from bsi_icp.registration import align as A

    rng = np.random.default_rng(5)
    X = rng.standard_normal((300, 3)) * [3.0, 1.0, 0.5]
    R = closest_rotation(rng.standard_normal((1, 3, 3)))[0]
    Y = 1.3 * X[rng.permutation(300)[:250]] @ R.T + [0.2, -0.1, 0.4] + 0.01 * rng.standard_normal((250, 3))
    starts = np.stack([np.eye(4)] + [A._similarity(s, closest_rotation(rng.standard_normal((1, 3, 3)))[0],
                                                   rng.standard_normal(3)) for s in (0.7, 1.0, 1.5)])
    M, rms = A.similarity_icp_batch(X, Y, starts, iters=12)
    for j in range(len(starts)):
        Mj, rj = A.similarity_icp(X, Y, starts[j], iters=12)
        np.testing.assert_allclose(M[j], Mj, atol=1e-12)
        assert rms[j] == pytest.approx(rj, rel=1e-12)
    Xm, d1, i1, d2, i2 = A._nearest_both(X, Y, starts, A.cKDTree(X), A.cKDTree(Y))
    D = np.linalg.norm(Xm[:, :, None] - Y[None, None], axis=3)        # (h, n, m)
    np.testing.assert_array_equal(i1, D.argmin(axis=2))
    np.testing.assert_array_equal(i2, D.argmin(axis=1))
    np.testing.assert_allclose(d1, D.min(axis=2), atol=1e-12)
    np.testing.assert_allclose(d2, D.min(axis=1), atol=1e-12)
