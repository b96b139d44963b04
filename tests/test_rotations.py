"""SO(3) geodesics and the weighted Karcher mean by Algorithm 2 (paper §6.3), against
independent references: scipy's Slerp and a Riemannian gradient descent with log/exp."""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation as Rot
from scipy.spatial.transform import Slerp

from bsi_icp import rotations as rot
from bsi_icp.errors import InputError


# ------------------------------------------------------------------ independent references
def ref_dist(A, B):
    """Geodesic distance θ of two rotations from ‖A − B‖_F = 2√2 sin(θ/2) (accurate near 0)."""
    c = np.linalg.norm(np.asarray(A) - np.asarray(B), axis=(-2, -1)) / (2 * np.sqrt(2))
    return 2 * np.arcsin(np.clip(c, 0, 1))


def ref_karcher(R, w, iters=2000):
    """Riemannian Karcher mean: M <- M exp(Σ w_j log(Mᵀ R_j)) (unit step, exact for w summing to 1
    at the fixed point), from the rotation of largest weight."""
    w = np.asarray(w, float) / np.sum(w)
    M = R[int(np.argmax(w))].copy()
    for _ in range(iters):
        g = w @ Rot.from_matrix(np.swapaxes(M, 0, 1)[None] @ R).as_rotvec()
        M = M @ Rot.from_rotvec(g).as_matrix()
        if np.linalg.norm(g) < 1e-14:
            break
    return M


def random_pair(rng, deg):
    Ga = Rot.random(random_state=rng).as_matrix()
    ax = rng.normal(size=3)
    Gb = Ga @ Rot.from_rotvec(np.radians(deg) * ax / np.linalg.norm(ax)).as_matrix()
    return Ga, Gb


def random_ball(rng, k, radius):
    """k rotations within ``radius`` of a random centre (a ball of diameter 2 radius)."""
    C = Rot.random(random_state=rng).as_matrix()
    v = rng.normal(size=(k, 3))
    v /= np.linalg.norm(v, axis=1)[:, None]
    r = radius * rng.uniform(0, 1, size=k) ** (1 / 3)
    return C @ Rot.from_rotvec(v * r[:, None]).as_matrix()


# ------------------------------------------------------------------ discrete energy
def test_discrete_energy_is_eq20_and_bounds_length():
    rng = np.random.default_rng(0)
    C = rng.normal(size=(2, 6, 3, 3))
    n = 5
    want = [n * sum(np.sum((c[i + 1] - c[i]) ** 2) for i in range(n)) for c in C]
    np.testing.assert_allclose(rot.discrete_energy(C), want, rtol=1e-12)
    lengths = np.array([sum(np.linalg.norm(c[i + 1] - c[i]) for i in range(n)) for c in C])
    assert np.all(lengths ** 2 <= rot.discrete_energy(C) + 1e-12)


# ------------------------------------------------------------------ geodesics
@pytest.mark.parametrize("deg", [10, 60, 120, 150, 170])
@pytest.mark.parametrize("n", [8, 13])
def test_geodesic_matches_slerp_at_constant_speed(deg, n):
    rng = np.random.default_rng(int(deg) * 100 + n)
    Ga, Gb = random_pair(rng, deg)
    g = rot.geodesic(Ga, Gb, n)
    assert g.curve.shape == (n + 1, 3, 3) and g.rotations.shape == (n + 1, 3, 3)
    np.testing.assert_array_equal(g.curve[0], Ga)
    np.testing.assert_array_equal(g.curve[-1], Gb)
    ref = Slerp([0, 1], Rot.from_matrix(np.stack([Ga, Gb])))(g.t).as_matrix()
    assert np.max(ref_dist(g.rotations, ref)) <= 1e-3
    steps = ref_dist(g.rotations[:-1], g.rotations[1:])
    assert np.max(steps) - np.min(steps) <= 1e-3
    chords = np.linalg.norm(np.diff(g.curve, axis=0), axis=(1, 2))
    assert np.max(chords) / np.min(chords) - 1 <= 1e-3
    # the optimized interior matrices themselves are (nearly) rotations
    assert g.so3_error <= 1e-3
    assert np.all(np.linalg.det(g.rotations) > 0)
    # constant speed: f(Υ) = length(Υ)², and f -> 2 dist² (‖skew(ω)‖_F = √2 |ω|) from below
    assert g.energy == pytest.approx(np.sum(chords) ** 2, rel=1e-5)
    assert g.energy <= 2 * np.radians(deg) ** 2 + 1e-9


def test_geodesic_energy_increases_with_n():
    Ga, Gb = random_pair(np.random.default_rng(3), 140)
    E = [rot.geodesic(Ga, Gb, n).energy for n in (1, 2, 4, 8)]
    assert np.all(np.diff(E) > 0)
    assert 2 * np.radians(140) ** 2 - E[-1] < E[-1] - E[-2]


def test_geodesic_near_antipodal_and_antipodal():
    Ga, Gb = random_pair(np.random.default_rng(4), 179.5)
    g = rot.geodesic(Ga, Gb, 8)
    ref = Slerp([0, 1], Rot.from_matrix(np.stack([Ga, Gb])))(g.t).as_matrix()
    assert np.max(ref_dist(g.rotations, ref)) <= 1e-3
    Gc = Ga @ Rot.from_rotvec([0, 0, np.pi]).as_matrix()
    with pytest.raises(InputError, match="antipodal"):
        rot.geodesic(Ga, Gc, 8)


def test_geodesic_one_segment_and_bad_input():
    Ga, Gb = random_pair(np.random.default_rng(5), 40)
    g = rot.geodesic(Ga, Gb, 1)
    np.testing.assert_array_equal(g.rotations, np.stack([Ga, Gb]))
    with pytest.raises(InputError, match="segments"):
        rot.geodesic(Ga, Gb, 0)
    with pytest.raises(InputError, match="not in SO"):
        rot.geodesic(Ga, 1.1 * Gb, 4)
    with pytest.raises(InputError, match="not in SO"):
        rot.geodesic(Ga, -Gb, 4)  # det −1


# ------------------------------------------------------------------ Karcher mean
@pytest.mark.parametrize("seed,k", [(0, 3), (1, 7), (2, 20)])
def test_karcher_mean_converges_to_riemannian_mean(seed, k):
    rng = np.random.default_rng(seed)
    R = random_ball(rng, k, 0.95 * np.pi / 2)
    w = rng.uniform(0.05, 1, size=k)
    M = ref_karcher(R, w)
    ns = (1, 2, 4, 8)
    res = [rot.karcher_mean(R, w, n) for n in ns]
    d = np.array([ref_dist(r.mean, M) for r in res])
    assert np.all(np.diff(d) < 0), d
    assert d[-1] <= 1e-2
    for r in res:
        assert np.linalg.det(r.mean) == pytest.approx(1.0, abs=1e-12)
        np.testing.assert_allclose(r.mean.T @ r.mean, np.eye(3), atol=1e-12)
        assert r.so3_error <= 1e-3
    # eq. (22a): increasing and converging to Σ w dist(M, R_j)² (times 2, the Frobenius metric)
    E = np.array([r.energy for r in res])
    assert np.all(np.diff(E) > 0)
    assert np.all(np.diff(np.diff(E)) < 0)
    limit = 2 * (w / w.sum()) @ ref_dist(M[None], R) ** 2
    assert E[-1] <= limit * (1 + 1e-6)
    assert limit - E[-1] < E[-1] - E[-2]
    assert res[-1].curves.shape == (k, 9, 3, 3)
    np.testing.assert_allclose(res[-1].curves[:, 0], R)
    np.testing.assert_allclose(res[-1].curves[:, -1], np.broadcast_to(res[-1].raw_mean, (k, 3, 3)))


def test_karcher_mean_is_left_and_right_invariant():
    rng = np.random.default_rng(7)
    R = random_ball(rng, 5, 1.0)
    w = rng.uniform(size=5)
    Q, P = Rot.random(2, random_state=rng).as_matrix()
    m = rot.karcher_mean(R, w, 4).mean
    assert ref_dist(rot.karcher_mean(Q @ R @ P, w, 4).mean, Q @ m @ P) <= 1e-6


def test_karcher_mean_of_two_lies_on_their_geodesic():
    Ga, Gb = random_pair(np.random.default_rng(8), 150)
    t = np.linspace(-0.2, 1.2, 14001)
    w = Rot.from_matrix(Ga.T @ Gb).as_rotvec()
    path = Ga @ Rot.from_rotvec(t[:, None] * w).as_matrix()
    for u in (0.25, 0.5, 0.8):
        m = rot.karcher_mean(np.stack([Ga, Gb]), [1 - u, u], 8).mean
        d = ref_dist(m[None], path)
        assert d.min() <= 2e-4                    # on the curve (grid spacing 1e-4 · 150°)
        assert abs(t[np.argmin(d)] - u) <= 3e-3   # at about the right time


def test_karcher_degenerate_inputs():
    rng = np.random.default_rng(9)
    R = random_ball(rng, 4, 1.0)
    one = rot.karcher_mean(R[:1], None, 8)
    np.testing.assert_array_equal(one.mean, R[0])
    assert one.energy == 0.0
    # zero weights drop their rotations; a single positive weight returns that rotation
    w = np.array([0.0, 2.0, 0.0, 1.0])
    a = rot.karcher_mean(R, w, 4)
    b = rot.karcher_mean(R[[1, 3]], w[[1, 3]], 4)
    assert ref_dist(a.mean, b.mean) <= 1e-9
    assert list(a.kept) == [1, 3]
    np.testing.assert_array_equal(rot.karcher_mean(R, [0, 0, 5, 0], 4).mean, R[2])
    # weights are normalized
    assert ref_dist(rot.karcher_mean(R, 3 * w, 4).mean, a.mean) <= 1e-9
    with pytest.raises(InputError, match="all weights are zero"):
        rot.karcher_mean(R, np.zeros(4), 4)
    with pytest.raises(InputError, match="non-negative"):
        rot.karcher_mean(R, [1, -1, 1, 1], 4)
    with pytest.raises(InputError, match="weights for 4"):
        rot.karcher_mean(R, [1, 1], 4)
    bad = R.copy()
    bad[2] *= 1.01
    with pytest.raises(InputError, match="rotation 2 is not in SO"):
        rot.karcher_mean(bad, None, 4)
    anti = np.stack([R[0], R[0] @ Rot.from_rotvec([np.pi, 0, 0]).as_matrix(), R[1]])
    with pytest.raises(InputError, match="antipodal"):
        rot.karcher_mean(anti, None, 4)
    # an antipodal rotation with zero weight is dropped, so the answer is defined
    assert ref_dist(rot.karcher_mean(anti, [1, 0, 1], 4).mean,
                    rot.karcher_mean(anti[[0, 2]], None, 4).mean) <= 1e-9


def test_solver_parameter_is_used():
    from bsi_icp.sv.solvers import get_solver

    class Counting:
        name = "counting"

        def __init__(self):
            self.inner, self.calls = get_solver("clarabel"), 0

        def solve(self, problem, warm=None):
            self.calls += 1
            assert problem.upper is None and problem.lower is not None and problem.d == 3
            return self.inner.solve(problem, warm)

    s = Counting()
    R = random_ball(np.random.default_rng(10), 3, 1.0)
    rot.karcher_mean(R, None, 3, solver=s)
    assert s.calls >= 3


# ------------------------------------------------------------------ Alexa vs ours (Figure 11)
def test_alexa_blend_leaves_the_border_geodesics_ours_does_not():
    from bsi_icp.rotations import border_errors, default_corners, grid_means

    C = default_corners()
    ours, alexa = grid_means(C, 3, 4)
    err = border_errors(C, ours, alexa)
    # corners are reproduced by both
    for X in (ours, alexa):
        for (r, c), j in zip([(0, 0), (0, -1), (-1, 0), (-1, -1)], range(4)):
            assert ref_dist(X[r, c], C[j]) <= 1e-9
    for name, (o_t, a_t, o_off, a_off) in err.items():
        assert o_off <= 1e-6, name
        assert a_off >= 1e-2, name
    # Alexa's blend is exact for commuting rotations (one axis)
    R = Rot.from_rotvec([[0, 0, 0.3], [0, 0, 1.4]]).as_matrix()
    u = 0.3
    assert ref_dist(rot.log_linear_blend(R, [1 - u, u]),
                    Rot.from_rotvec([0, 0, 0.3 + u * 1.1]).as_matrix()) <= 1e-12


def test_distance_to_geodesic_against_sampling():
    A, B, X = Rot.random(3, random_state=11).as_matrix()
    t = np.linspace(-1.5, 2.5, 40001)
    w = Rot.from_matrix(A.T @ B).as_rotvec()
    G = A @ Rot.from_rotvec(t[:, None] * w).as_matrix()
    assert rot.distance_to_geodesic(X, A, B) == pytest.approx(ref_dist(X[None], G).min(), abs=1e-6)


# ------------------------------------------------------------------ CLI
@pytest.fixture
def runner():
    from typer.testing import CliRunner

    return CliRunner()


def _invoke(runner, args):
    from bsi_icp.commands.rotations import app

    return runner.invoke(app, args)


def _sample(k=4, seed=12):
    rng = np.random.default_rng(seed)
    return random_ball(rng, k, 1.0), rng.uniform(0.2, 1, size=k)


def test_cli_mean_quaternion_csv(runner, tmp_path):
    R, w = _sample()
    q = Rot.from_matrix(R).as_quat()[:, [3, 0, 1, 2]]
    q[1] *= -1  # q and −q are the same rotation
    f = tmp_path / "q.csv"
    f.write_text("# test\nqw,qx,qy,qz,weight\n" + "\n".join(",".join(f"{v:.17g}" for v in [*qi, wi]) for qi, wi in zip(q, w)))
    res = _invoke(runner, ["mean", str(f), "-n", "4"])
    assert res.exit_code == 0, res.output
    head, row = res.output.strip().splitlines()
    assert head == "qw,qx,qy,qz"
    vals = np.array([float(v) for v in row.split(",")])
    assert vals[0] >= 0
    got = Rot.from_quat(vals[[1, 2, 3, 0]]).as_matrix()
    assert ref_dist(got, rot.karcher_mean(R, w, 4).mean) <= 1e-9


def test_cli_mean_matrix_headerless_and_axis_angle_json(runner, tmp_path):
    R, w = _sample(3)
    f = tmp_path / "m.csv"
    f.write_text("\n".join(",".join(f"{v:.9f}" for v in r.ravel()) for r in R))
    res = _invoke(runner, ["mean", str(f), "-n", "4"])
    assert res.exit_code == 0, res.output
    lines = res.output.strip().splitlines()
    assert lines[0].startswith("m00,m01")
    M = np.array([float(v) for v in lines[1].split(",")]).reshape(3, 3)
    ref = rot.karcher_mean(R, None, 4).mean
    assert ref_dist(M, ref) <= 1e-6
    rv = Rot.from_matrix(R).as_rotvec()
    ang = np.linalg.norm(rv, axis=1)
    entries = [{"axis": list(v / a), "angle_deg": float(np.degrees(a)), "weight": float(wi)}
               for v, a, wi in zip(rv, ang, w)]
    j = tmp_path / "r.json"
    j.write_text(json.dumps({"rotations": entries}, indent=1))
    res = _invoke(runner, ["mean", str(j), "-n", "4"])
    assert res.exit_code == 0, res.output
    out = json.loads(res.output)
    got = Rot.from_rotvec(np.radians(out["angle_deg"]) * np.array(out["axis"])).as_matrix()
    assert ref_dist(got, rot.karcher_mean(R, w, 4).mean) <= 1e-7  # the solver tolerance: the file path rounds the input


@pytest.mark.parametrize("name,text,where", [
    ("a.csv", "qw,qx,qy,qz\n1,0,0,0\n1,0,zz,0\n", "a.csv:3"),
    ("b.csv", "qw,qx,qy,qz\n1,0,0,0\n1,0,0\n", "b.csv:3"),
    ("c.csv", "1,0,0,0,0,0,0,0,1\n1,0,0,0,1,0,0,0,1\n", "c.csv:1"),
    ("d.csv", "1,0,0,0,1,0,0,0,1\n1,0,0,0,1,0,0,0,-1\n", "d.csv:2"),
    ("e.csv", "foo,bar\n1,2\n", "e.csv:1"),
    ("f.csv", "1,2,3\n", "f.csv:1"),
    ("g.csv", "qw,qx,qy,qz,weight\n1,0,0,0,-1\n", "g.csv:2"),
    ("h.csv", "qw,qx,qy,qz\n0,0,0,0\n", "h.csv:2"),
    ("i.json", '{"rotations": [\n {"quaternion": [1,0,0,0]},\n {"quaternion": [1,0,0]}\n]}', "i.json:3"),
    ("j.json", '{"rotations": [\n {"quaternion": [1,0,0,0]},\n {"matrix": [[1,0,0],[0,1,0],[0,0,1]]}\n]}',
     "j.json:3"),
    ("k.json", '{"rotations": [\n {"quaternion": [1,0,0,0]}\n', "k.json:3"),
    ("l.csv", "qw,qx,qy,qz\n1,0,0,0\n0,1,0,0\n", "l.csv:3"),
    ("m.csv", "qw,qx,qy,qz,weight\n1,0,0,0,0\n0.5,0.5,0.5,0.5,0\n", "m.csv"),
])
def test_cli_mean_bad_files(runner, tmp_path, name, text, where):
    f = tmp_path / name
    f.write_text(text)
    res = _invoke(runner, ["mean", str(f)])
    assert isinstance(res.exception, InputError), res.output
    assert str(res.exception).startswith(str(tmp_path / where))


def test_cli_standalone_prints_one_line_and_exits_2(tmp_path, capsys):
    from bsi_icp.commands.rotations import main

    f = tmp_path / "bad.csv"
    f.write_text("qw,qx,qy,qz\n1,0,x,0\n")
    with pytest.raises(SystemExit) as exc:
        main(["mean", str(f)])
    assert exc.value.code == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: ") and ":2:" in err and len(err.splitlines()) == 1


def test_cli_grid_writes_png(runner, tmp_path):
    out = tmp_path / "g.png"
    res = _invoke(runner, ["grid", "-o", str(out), "--size", "3", "-n", "2"])
    assert res.exit_code == 0, res.output
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "alexa" in res.output


# ------------------------------------------------------------------ slow: more sets, larger n
@pytest.mark.slow
def test_karcher_many_sets_slow():
    rng = np.random.default_rng(100)
    for _ in range(10):
        k = int(rng.integers(3, 21))
        R = random_ball(rng, k, 0.99 * np.pi / 2)
        w = rng.dirichlet(np.ones(k) * 0.5)
        M = ref_karcher(R, w)
        d = [ref_dist(rot.karcher_mean(R, w, n).mean, M) for n in (2, 4, 8, 16)]
        assert np.all(np.diff(d) < 0) and d[2] <= 1e-2 and d[3] <= 3e-3


@pytest.mark.slow
def test_geodesic_many_pairs_slow():
    rng = np.random.default_rng(101)
    for _ in range(20):
        deg = rng.uniform(1, 170)
        Ga, Gb = random_pair(rng, deg)
        for n in (8, 32):
            g = rot.geodesic(Ga, Gb, n)
            ref = Slerp([0, 1], Rot.from_matrix(np.stack([Ga, Gb])))(g.t).as_matrix()
            assert np.max(ref_dist(g.rotations, ref)) <= 1e-3
