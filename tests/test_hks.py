"""mesh.hks: cotangent Laplacian, lumped mass, eigenpairs, scale-normalized HKS."""

import numpy as np
import open3d as o3d
import pytest

from bsi_icp.mesh.hks import (cotangent_laplacian, hks, hks_pair, laplace_eigenpairs, mass_matrix,
                              point_cloud_laplacian, hks_times, surface_area)


def sphere(res=20):
    m = o3d.geometry.TriangleMesh.create_sphere(radius=1.0, resolution=res)
    return np.asarray(m.vertices), np.asarray(m.triangles).astype(np.int64)


def blob(res=16):
    V, F = sphere(res)
    x, y, z = V.T
    return np.c_[2 * x, y + 0.3 * x ** 2, 0.6 * z + 0.2 * x * y], F


def test_laplacian_symmetric_psd_and_mass_is_area():
    V, F = blob()
    L = cotangent_laplacian(V, F)
    assert abs(L - L.T).max() < 1e-12
    np.testing.assert_allclose(np.asarray(L.sum(axis=1)).ravel(), 0, atol=1e-10)
    # Dirichlet energy of a linear function equals |grad|² × area (exact for linear fields)
    area = 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()
    assert mass_matrix(V, F).diagonal().sum() == pytest.approx(area, rel=1e-12)
    w = np.linalg.eigvalsh(L.toarray())
    assert w.min() > -1e-9


def test_sphere_spectrum():
    V, F = sphere(30)
    evals, evecs = laplace_eigenpairs(V, F, k=10)
    assert abs(evals[0]) < 1e-6
    np.testing.assert_allclose(evals[1:4], 2.0, rtol=0.02)   # l(l+1), l = 1
    np.testing.assert_allclose(evals[4:9], 6.0, rtol=0.03)   # l = 2
    M = mass_matrix(V, F)
    np.testing.assert_allclose(evecs.T @ (M @ evecs), np.eye(10), atol=1e-8)


def test_hks_invariant_to_similarity():
    V, F = blob()
    H = hks(V, F, n_times=8, k=40)
    Q, _ = np.linalg.qr(np.random.default_rng(3).normal(size=(3, 3)))
    H2 = hks(3.7 * V @ Q.T + 5.0, F, n_times=8, k=40)
    np.testing.assert_allclose(H2, H, rtol=1e-6, atol=1e-8)
    assert H.shape == (len(V), 8)
    # area-weighted mean of every column is 1 (the normalization) and the signature varies
    m = mass_matrix(V, F).diagonal()
    np.testing.assert_allclose(m @ H / m.sum(), 1.0, rtol=1e-8)
    assert H[:, 0].std() > 1e-3


def test_hks_pair_shares_times():
    V, F = blob()
    HS, HT = hks_pair(V, F, 2.0 * V, F, n_times=6, k=30)
    np.testing.assert_allclose(HS, HT, rtol=1e-6)


def test_small_mesh_reduces_k():
    V, F = sphere(3)
    e, v = laplace_eigenpairs(V, F, k=100)
    assert len(e) == len(V) - 2


def test_point_cloud_fallback_tracks_mesh_hks():
    V, F = blob(24)
    L, M = point_cloud_laplacian(V)
    assert abs(L - L.T).max() < 1e-10
    evals, _ = laplace_eigenpairs(V, F, 30)
    times = hks_times(evals, surface_area(V, F), 4)
    Hm = hks(V, F, k=30, times=times)
    Hp = hks(V, None, k=30, times=times)
    # the kNN heat kernel follows the mesh at the larger scales (short times depend on sampling)
    for j in (2, 3):
        assert np.corrcoef(Hm[:, j], Hp[:, j])[0, 1] > 0.8


def test_signatures_on_a_decimated_copy_match_the_full_resolution_ones():
    from bsi_icp.mesh.shapes import blob as knobbly, bend

    V, F = knobbly(subdivisions=5)   # 10 242 vertices
    W = bend(V)
    full = hks_pair(V, F, W, F, k=60)
    red = hks_pair(V, F, W, F, k=60, vertices=2000)
    for a, b in zip(full, red):
        assert a.shape == b.shape
        rel = np.linalg.norm(a - b, axis=1).mean() / np.linalg.norm(a, axis=1).mean()
        assert rel < 0.015
    # the copy is what is measured: a 100-vertex copy is farther off
    coarse = hks_pair(V, F, W, F, k=60, vertices=100)[0]
    assert np.linalg.norm(full[0] - coarse, axis=1).mean() / np.linalg.norm(full[0], axis=1).mean() > 0.03
