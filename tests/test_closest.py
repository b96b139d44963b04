"""mesh.closest: exact point-on-triangle against a brute-force reference."""

import numpy as np
import open3d as o3d

from bsi_icp.mesh.closest import Closest, SurfaceIndex, face_normals, mesh_normals, vertex_normals


def _brute(P, V, F):
    """Reference: for every point and triangle, project on the plane; if outside the
    triangle use the closest of the three clamped edge projections; keep the nearest."""
    A, B, C = V[F[:, 0]], V[F[:, 1]], V[F[:, 2]]
    best = np.full(len(P), np.inf)
    pts = np.zeros_like(P)
    for i, p in enumerate(P):
        N = np.cross(B - A, C - A)
        N /= np.linalg.norm(N, axis=1, keepdims=True)
        q = p - np.sum((p - A) * N, axis=1, keepdims=True) * N
        # inside test by same-side signs
        def side(X, Y):
            return np.sum(np.cross(Y - X, q - X) * N, axis=1)
        inside = (side(A, B) >= 0) & (side(B, C) >= 0) & (side(C, A) >= 0)
        cands = [np.where(inside[:, None], q, np.inf)]
        for X, Y in ((A, B), (B, C), (C, A)):
            e = Y - X
            t = np.clip(np.sum((p - X) * e, axis=1) / np.sum(e * e, axis=1), 0, 1)
            cands.append(X + t[:, None] * e)
        cands = np.stack(cands)                      # (4, m, 3)
        d = np.linalg.norm(cands - p, axis=2)
        j = np.unravel_index(np.argmin(d), d.shape)
        best[i], pts[i] = d[j], cands[j]
    return best, pts


def _mesh():
    m = o3d.geometry.TriangleMesh.create_torus(torus_radius=1.0, tube_radius=0.3, radial_resolution=12,
                                                tubular_resolution=8)
    V = np.asarray(m.vertices) * [1.0, 0.7, 1.3] + [3.0, -2.0, 1.0]
    return V, np.asarray(m.triangles).astype(np.int64)


def test_closest_points_match_brute_force():
    V, F = _mesh()
    rng = np.random.default_rng(0)
    P = V.mean(0) + rng.normal(scale=1.2, size=(300, 3))
    c = SurfaceIndex(V, F).query(P)
    d_ref, p_ref = _brute(P, V, F)
    np.testing.assert_allclose(c.dist, d_ref, atol=1e-6 * np.ptp(V))
    np.testing.assert_allclose(c.points, p_ref, atol=1e-5)
    # the barycentric form gives the same point, on the reported triangle
    assert np.all(c.bary >= -1e-12) and np.allclose(c.bary.sum(1), 1)
    np.testing.assert_allclose(np.einsum("nk,nkd->nd", c.bary, V[c.corners]), c.points, atol=1e-12)
    np.testing.assert_array_equal(c.corners, F[c.face])
    np.testing.assert_allclose(c.interpolate(V), c.points, atol=1e-12)


def _one_triangle(A, B, C):
    return SurfaceIndex(np.array([A, B, C], float), np.array([[0, 1, 2]]))


def test_triangle_regions():
    index = _one_triangle([0, 0, 0], [1, 0, 0], [0, 1, 0])
    for p, q, b in [([0.2, 0.3, 1], [0.2, 0.3, 0], [0.5, 0.2, 0.3]),      # face
                    ([-1, -1, 0], [0, 0, 0], [1, 0, 0]),                   # corner A
                    ([2, -1, 0], [1, 0, 0], [0, 1, 0]),                    # corner B
                    ([-0.5, 2, 1], [0, 1, 0], [0, 0, 1]),                  # corner C
                    ([0.5, -1, 2], [0.5, 0, 0], [0.5, 0.5, 0]),            # edge AB
                    ([1, 1, 0], [0.5, 0.5, 0], [0, 0.5, 0.5]),             # edge BC
                    ([-1, 0.5, 0], [0, 0.5, 0], [0.5, 0, 0.5])]:           # edge CA
        c = index.query(np.array([p], float))
        np.testing.assert_allclose(c.points[0], q, atol=1e-12)
        np.testing.assert_allclose(c.bary[0], b, atol=1e-12)
        np.testing.assert_allclose(c.dist[0], np.linalg.norm(np.subtract(p, q)), atol=1e-12)


def test_degenerate_triangle_uses_edges():
    for V in ([0, 0, 0.0], [1, 0, 0.0], [2, 0, 0.0]), ([0, 0, 0.0], [0, 0, 0.0], [0, 0, 0.0]):
        c = _one_triangle(*V).query(np.array([[1.5, 1.0, 0.0]]))
        q = np.clip([1.5, 0, 0], 0, np.max(V))
        np.testing.assert_allclose(c.points[0], q, atol=1e-12)
        np.testing.assert_allclose(c.bary[0] @ np.array(V), q, atol=1e-12)


def test_point_cloud_nearest():
    rng = np.random.default_rng(1)
    V = rng.random((200, 3))
    P = rng.random((50, 3))
    c = SurfaceIndex(V, None).query(P)
    ref = np.argmin(np.linalg.norm(P[:, None] - V[None], axis=2), axis=1)
    np.testing.assert_array_equal(c.corners[:, 0], ref)
    np.testing.assert_allclose(c.points, V[ref])


def test_vertex_normals_point_outward_on_sphere():
    m = o3d.geometry.TriangleMesh.create_sphere(radius=2.0, resolution=10)
    V, F = np.asarray(m.vertices), np.asarray(m.triangles)
    N = vertex_normals(V, F)
    assert np.min(np.sum(N * V / 2.0, axis=1)) > 0.98
    Np = vertex_normals(V, None)
    assert np.min(np.abs(np.sum(Np * V / 2.0, axis=1))) > 0.95


def test_interpolation_is_the_barycentric_sum_for_every_value_shape():
    """Closest.interpolate: Σ_k bary_k values[corner_k] to the bit, for scalar, vector and
    matrix values per vertex, and for integer values (the plain path)."""
    rng = np.random.default_rng(3)
    n_V = 50
    bary = rng.random((40, 3))
    bary /= bary.sum(axis=1, keepdims=True)
    c = Closest(np.zeros((40, 3)), np.zeros(40), np.zeros(40, np.int64), rng.integers(0, n_V, (40, 3)), bary)
    for values in (rng.random(n_V), rng.random((n_V, 16)), rng.random((n_V, 3, 3)), rng.integers(0, 9, (n_V, 2))):
        b = bary.reshape(bary.shape + (1,) * (values.ndim - 1))
        ref = b[:, 0] * values[c.corners[:, 0]] + b[:, 1] * values[c.corners[:, 1]] + b[:, 2] * values[c.corners[:, 2]]
        out = c.interpolate(values)
        assert out.shape == ref.shape
        np.testing.assert_array_equal(out, ref)


def test_mesh_normals_are_the_face_and_vertex_normals_to_the_bit():
    V, F = _mesh()
    V = V + 0.01 * np.random.default_rng(4).standard_normal(V.shape)
    fn, vn = mesh_normals(V, F)
    np.testing.assert_array_equal(fn, face_normals(V, F))
    np.testing.assert_array_equal(vn, vertex_normals(V, F))
