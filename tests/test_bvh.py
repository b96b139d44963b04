"""mesh.bvh through SurfaceIndex: exact closest points against brute force, the refitted
hierarchy of a moved surface, and the within-radius test."""

import numpy as np
import pytest

from bsi_icp.mesh import bvh
from bsi_icp.mesh.closest import SurfaceIndex
from bsi_icp.mesh.shapes import demo_pair


def _brute(P, V, F):
    """Closest distance of each point to every triangle, by each triangle's one-triangle index."""
    d = np.full(len(P), np.inf)
    for f in F:
        d = np.minimum(d, SurfaceIndex(V[f], np.array([[0, 1, 2]])).query(P).dist)
    return d


def _sampled_brute(P, V, F):
    """Reference without the hierarchy: the plane projection inside the triangle, else the
    nearest of the three clamped edges, over all triangles at once."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    N = np.cross(B - A, C - A)
    area2 = np.linalg.norm(N, axis=1)
    out = np.empty(len(P))
    for i, p in enumerate(P):
        cands = []
        for X, Y in ((A, B), (B, C), (C, A)):
            e = Y - X
            t = np.clip(np.einsum("ij,ij->i", p - X, e) / np.maximum(np.einsum("ij,ij->i", e, e), 1e-300), 0, 1)
            cands.append(np.linalg.norm(X + t[:, None] * e - p, axis=1))
        n = N / np.maximum(area2, 1e-300)[:, None]
        h = np.einsum("ij,ij->i", p - A, n)
        q = p - h[:, None] * n

        def side(X, Y):
            return np.einsum("ij,ij->i", np.cross(Y - X, q - X), N)

        inside = (side(A, B) >= 0) & (side(B, C) >= 0) & (side(C, A) >= 0) & (area2 > 0)
        cands.append(np.where(inside, np.abs(h), np.inf))
        out[i] = np.min(cands)
    return out


def _surface():
    SV, SF, _, _ = demo_pair(0)
    return np.asarray(SV, float), np.asarray(SF, np.int64)


def test_closest_points_are_the_exact_ones_on_the_reported_triangle():
    V, F = _surface()
    rng = np.random.default_rng(0)
    diag = np.linalg.norm(np.ptp(V, axis=0))
    P = np.concatenate([V + 0.02 * diag * rng.standard_normal(V.shape),             # near the surface
                        V.mean(0) + 0.6 * diag * rng.standard_normal((200, 3))])   # far from it
    c = SurfaceIndex(V, F).query(P)
    np.testing.assert_allclose(c.dist, _sampled_brute(P, V, F), rtol=0, atol=1e-12 * diag)
    assert np.all(c.bary >= 0) and np.allclose(c.bary.sum(1), 1, atol=1e-12)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", c.bary, V[c.corners]), c.points, atol=1e-12 * diag)
    np.testing.assert_allclose(np.linalg.norm(c.points - P, axis=1), c.dist, atol=1e-12 * diag)


@pytest.mark.parametrize("leaf", [1, 2, 4, 9])
def test_every_leaf_size_finds_the_same_distances(leaf, monkeypatch):
    V, F = _surface()
    P = np.random.default_rng(1).standard_normal((300, 3)) * np.ptp(V, axis=0) + V.mean(0)
    monkeypatch.setattr(bvh, "LEAF", leaf)
    np.testing.assert_allclose(SurfaceIndex(V, F).query(P).dist, _brute(P, V, F), atol=1e-13)


def test_a_moved_index_answers_like_a_new_one():
    V, F = _surface()
    index = SurfaceIndex(V, F)
    rng = np.random.default_rng(2)
    bent = V + 0.3 * np.sin(3 * V[:, [1, 2, 0]]) + 0.05 * rng.standard_normal(V.shape)  # boxes move a lot
    P = bent + 0.05 * rng.standard_normal(V.shape)
    moved, fresh = index.moved(bent).query(P), SurfaceIndex(bent, F).query(P)
    np.testing.assert_allclose(moved.dist, fresh.dist, atol=1e-13)
    np.testing.assert_allclose(moved.points, fresh.points, atol=1e-12)
    # the old index still answers for the old vertices: moved() does not change it
    np.testing.assert_allclose(index.query(P).dist, SurfaceIndex(V, F).query(P).dist, atol=1e-13)
    with pytest.raises(ValueError):
        index.moved(bent[:-1])


def test_within_a_radius_agrees_with_the_distance():
    V, F = _surface()
    rng = np.random.default_rng(3)
    P = V.mean(0) + rng.standard_normal((2000, 3)) * np.ptp(V, axis=0)
    index = SurfaceIndex(V, F)
    d = index.query(P).dist
    for r in (0.0, np.quantile(d, 0.1), np.quantile(d, 0.5), d.max() + 1):
        np.testing.assert_array_equal(index.within(P, r), d <= r)
    face, _, _, dist = bvh.query(index._bvh, P, radius=np.quantile(d, 0.5))
    assert np.all((face == -1) == np.isinf(dist)) and np.all(np.isinf(dist) == (d > np.quantile(d, 0.5)))
    cloud = SurfaceIndex(V, None)
    dc = cloud.query(P).dist
    np.testing.assert_array_equal(cloud.within(P, np.median(dc)), dc <= np.median(dc))


def test_degenerate_triangles_among_good_ones():
    V, F = _surface()
    V = np.concatenate([V, [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0], [2.0, 2.0, 2.0]]])
    n = len(V)
    F = np.concatenate([F, [[n - 3, n - 2, n - 1], [n - 1, n - 1, n - 1]]])   # a segment and a point
    P = np.random.default_rng(4).standard_normal((200, 3)) * 2.0
    np.testing.assert_allclose(SurfaceIndex(V, F).query(P).dist, _brute(P, V, F), atol=1e-13)


def test_any_hint_gives_the_same_closest_points():
    """A hint only starts the bound: the last match, a random triangle, the farthest one or
    none give the same distances and points, with or without a radius."""
    V, F = _surface()
    rng = np.random.default_rng(5)
    diag = np.linalg.norm(np.ptp(V, axis=0))
    P = np.concatenate([V + 0.02 * diag * rng.standard_normal(V.shape), V.mean(0) + 0.6 * diag * rng.standard_normal((200, 3))])
    index = SurfaceIndex(V, F)
    cold = index.query(P)
    far = np.argmax(np.linalg.norm(V[F].mean(axis=1)[None, :, :] - P[:50, None, :], axis=2), axis=1)
    moved = P + 0.01 * diag * rng.standard_normal(P.shape)
    hints = {"last": index.query(moved).face, "random": rng.integers(0, len(F), len(P)),
             "far": np.resize(far, len(P)), "some none": np.where(rng.random(len(P)) < 0.5, -1, cold.face)}
    for name, hint in hints.items():
        c = index.query(P, hint=hint)
        np.testing.assert_array_equal(c.dist, cold.dist, err_msg=name)
        np.testing.assert_allclose(c.points, cold.points, atol=1e-12 * diag, err_msg=name)
        np.testing.assert_allclose(np.einsum("nk,nkd->nd", c.bary, V[c.corners]), c.points, atol=1e-12 * diag)
    r = np.quantile(cold.dist, 0.5)
    face, _, _, dist = bvh.query(index._bvh, P, radius=r, hint=hints["far"])   # a hint beyond the radius
    assert np.all((face == -1) == (cold.dist > r))
    np.testing.assert_array_equal(dist[face >= 0], cold.dist[face >= 0])
    with pytest.raises(ValueError):
        index.query(P, hint=cold.face[:-1])
