"""A saved registration applied to other data: load, transform, inverse, ``bsi-icp apply``."""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import bsi_icp
from bsi_icp.cli import main
from bsi_icp.errors import InputError
from bsi_icp.mesh.closest import SurfaceIndex
from bsi_icp.mesh.io import load_surface, save_surface
from bsi_icp.mesh.shapes import demo_pair
from bsi_icp.mesh.tetmesh import boundary_face_owners
from bsi_icp.registration.api import register
from bsi_icp.registration.transfer import apply_similarity, barycentrics

ROOT = Path(__file__).resolve().parents[1]
FAST = {"align": "similarity", "cage": "enclosing", "cage_tets": 200, "iterations": 2, "k_max": 1.3,
        "delta": 0.1, "hks_eigenpairs": 10, "hks_times": 4}


@pytest.fixture(scope="module")
def saved(tmp_path_factory):
    d = tmp_path_factory.mktemp("apply")
    SV, SF, TV, TF = demo_pair(seed=2, subdivisions=3)
    save_surface(d / "s.ply", SV, SF)
    save_surface(d / "t.ply", TV, TF)
    res = register(d / "s.ply", d / "t.ply", FAST)
    res.save(d / "out")
    return res, d


def run(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    cap = capsys.readouterr()
    return exc.value.code, cap.err.strip().splitlines(), cap.out


def ok(args, capsys):
    code, err, out = run(args, capsys)
    assert code in (0, None), err
    return out


def random_in_cage(V, T, n, rng):
    """n points uniformly distributed in the tet mesh (V, T)."""
    X = V[T]
    vol = np.abs(np.linalg.det(X[:, 1:] - X[:, :1]))
    j = rng.choice(len(T), n, p=vol / vol.sum())
    return np.einsum("nk,nkd->nd", rng.dirichlet(np.ones(4), n), X[j])


def brute_inside(V, T, P, tol=1e-10):
    """Mask of the points in some tet, by the barycentrics in every tet."""
    X = V[T]
    D = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    lam = np.einsum("mab,nmb->nma", np.linalg.inv(D), P[:, None, :] - X[None, :, 0])
    lam = np.concatenate([1 - lam.sum(axis=2, keepdims=True), lam], axis=2)
    return (lam.min(axis=2) >= -tol).any(axis=1)


def test_forward_reproduces_the_written_deformed_source(saved, capsys):
    res, d = saved
    ok(["apply", str(d / "out"), str(d / "s.ply"), "-o", str(d / "fwd.ply")], capsys)
    got = load_surface(d / "fwd.ply", repair=False)
    written = load_surface(d / "out" / "s_deformed.ply", repair=False)
    diag = np.linalg.norm(np.ptp(written.V, axis=0))
    assert np.abs(got.V - written.V).max() <= 1e-10 * diag
    np.testing.assert_array_equal(got.F, written.F)
    assert not np.allclose(res.alignment, np.eye(4))   # the alignment is part of the map


def test_round_trips_1e5_points_inside_the_cage(saved):
    res, _ = saved
    rng = np.random.default_rng(0)
    r = bsi_icp.load(Path(res.source_path).parent / "out")
    Minv = np.linalg.inv(r.alignment)
    P = apply_similarity(Minv, random_in_cage(r.cage_V, r.cage_T, 100_000, rng))
    diag_s = np.linalg.norm(np.ptp(P, axis=0))
    back = r.inverse(r.transform(P))
    assert np.abs(back - P).max() <= 1e-9 * diag_s
    Q = random_in_cage(r.cage_U, r.cage_T, 100_000, rng)
    diag_t = np.linalg.norm(np.ptp(Q, axis=0))
    assert np.abs(r.transform(r.inverse(Q)) - Q).max() <= 1e-9 * diag_t
    # and the map is not the identity: the round trip tests something
    assert np.abs(r.transform(P) - P).max() > 1e-3 * diag_s


def test_extrapolate_flags_exactly_the_points_outside(saved):
    res, _ = saved
    rng = np.random.default_rng(1)
    CV, CT = res.cage_V, res.cage_T
    lo, hi = CV.min(axis=0), CV.max(axis=0)
    X = lo + (hi - lo) * rng.uniform(-0.3, 1.3, size=(1500, 3))    # in the rest-cage frame
    truth = ~brute_inside(CV, CT, X)
    assert 100 < truth.sum() < len(X) - 100
    P = apply_similarity(np.linalg.inv(res.alignment), X)
    with pytest.raises(InputError, match=f"{int(truth.sum())} of {len(X)} points lie outside"):
        res.transform(P)
    got = res.cage_map.forward(P, outside="extrapolate")
    np.testing.assert_array_equal(got.outside, truth)
    # an outside point takes the affine map of its nearest tet
    F, owner = boundary_face_owners(CT)
    out = np.flatnonzero(truth)[:50]
    one = np.array([[0, 1, 2]])
    dist = np.stack([SurfaceIndex(CV[F[f]], one).query(X[out]).dist for f in range(len(F))], 1)
    nearest = dist.min(axis=1)
    used = np.array([dist[i, owner == got.tet[o]].min() for i, o in enumerate(out)])
    assert np.all(used <= nearest + 1e-6 * np.linalg.norm(hi - lo))
    lam = barycentrics(CV, CT, got.tet[out], X[out])
    np.testing.assert_allclose(got.points[out], np.einsum("nk,nkd->nd", lam, res.cage_U[CT[got.tet[out]]]),
                               atol=1e-12 * np.linalg.norm(hi - lo))
    # inverse: the deformed cage's outside points
    Q = got.points
    truth_q = ~brute_inside(res.cage_U, CT, Q)
    back = res.cage_map.backward(Q, outside="extrapolate")
    np.testing.assert_array_equal(back.outside, truth_q)


def test_a_saved_result_loads_in_a_new_process_with_the_same_bits(saved, tmp_path):
    res, d = saved
    rng = np.random.default_rng(3)
    P = apply_similarity(np.linalg.inv(res.alignment), random_in_cage(res.cage_V, res.cage_T, 2000, rng))
    np.save(tmp_path / "P.npy", P)
    code = ("import sys, numpy as np, bsi_icp; r = bsi_icp.load(sys.argv[1]); P = np.load(sys.argv[2]); "
            "np.save(sys.argv[3], r.transform(P)); np.save(sys.argv[4], r.inverse(r.transform(P)))")
    # the same environment: OPENBLAS_CORETYPE and the like pick the BLAS kernels, and so the last bits
    subprocess.run([sys.executable, "-c", code, str(d / "out"), str(tmp_path / "P.npy"), str(tmp_path / "Y.npy"),
                    str(tmp_path / "B.npy")], check=True, cwd=ROOT, env={**os.environ, "PYTHONPATH": str(ROOT)})
    assert np.array_equal(np.load(tmp_path / "Y.npy"), res.transform(P))
    assert np.array_equal(np.load(tmp_path / "B.npy"), res.inverse(res.transform(P)))


def test_loaded_result_holds_the_saved_arrays(saved):
    res, d = saved
    r = bsi_icp.load(d / "out")
    for k in ("cage_V", "cage_U", "cage_T", "alignment", "deformed_V", "source_F", "source_V", "target_V"):
        assert np.array_equal(getattr(r, k), getattr(res, k)), k
    assert r.method == res.method and r.metrics["iterations"] == res.metrics["iterations"]


def test_mesh_inputs_keep_their_connectivity_and_the_inverse_maps_back(saved, capsys):
    res, d = saved
    ok(["apply", str(d / "out"), str(d / "s.ply"), "-o", str(d / "fwd.obj")], capsys)
    ok(["apply", str(d / "out"), str(d / "fwd.obj"), "-o", str(d / "back.vtu"), "--inverse"], capsys)
    S, B = load_surface(d / "s.ply", repair=False), load_surface(d / "back.vtu", repair=False)
    np.testing.assert_array_equal(B.F, S.F)
    assert np.abs(B.V - S.V).max() <= 1e-9 * np.linalg.norm(np.ptp(S.V, axis=0))


def test_point_clouds_and_csv_with_flags(saved, capsys, tmp_path):
    res, d = saved
    P = np.r_[res.source_V[:5], res.source_V[:2] * 10 + 5]     # the last two far outside
    np.savetxt(tmp_path / "p.xyz", P)
    out = ok(["apply", str(d / "out"), str(tmp_path / "p.xyz"), "-o", str(tmp_path / "p.ply"),
              "--outside", "extrapolate"], capsys)
    assert "2 outside the cage" in out
    import meshio

    m = meshio.read(tmp_path / "p.ply")
    np.testing.assert_array_equal(m.point_data["outside"], [0, 0, 0, 0, 0, 1, 1])
    np.testing.assert_allclose(m.points[:5], res.deformed_V[:5], atol=1e-12)
    (tmp_path / "p.csv").write_text("id,X,Y,Z\n" + "".join(f"p{i},{float(a)!r},{float(b)!r},{float(c)!r}\n" for i, (a, b, c) in enumerate(P)))
    ok(["apply", str(d / "out"), str(tmp_path / "p.csv"), "-o", str(tmp_path / "o.csv"), "--outside", "extrapolate"],
       capsys)
    lines = (tmp_path / "o.csv").read_text().splitlines()
    assert lines[0] == "id,X,Y,Z,outside" and lines[1].startswith("p0,") and lines[-1].endswith(",1")
    got = np.array([[float(v) for v in ln.split(",")[1:4]] for ln in lines[1:]])
    np.testing.assert_array_equal(got, m.points)


def test_landmarks_give_the_nearest_target_vertex_and_its_distance(saved, capsys, tmp_path):
    res, d = saved
    (tmp_path / "lm.txt").write_text("# source vertex, pairs, a point\n3\n10 10\n" + " ".join(repr(float(v)) for v in res.source_V[7]) + "\n")
    ok(["apply", str(d / "out"), str(tmp_path / "lm.txt"), "-o", str(tmp_path / "lm.csv")], capsys)
    lines = (tmp_path / "lm.csv").read_text().splitlines()
    head = lines[0].split(",")
    rows = [dict(zip(head, ln.split(","))) for ln in lines[1:]]
    assert [int(r["line"]) for r in rows] == [2, 3, 4]
    Y = np.array([[float(r[k]) for k in "xyz"] for r in rows])
    np.testing.assert_allclose(Y, res.deformed_V[[3, 10, 7]], atol=1e-12)
    D = np.linalg.norm(Y[:, None] - res.target_V[None], axis=2)
    assert [int(r["nearest_target_vertex"]) for r in rows] == list(D.argmin(axis=1))
    np.testing.assert_allclose([float(r["nearest_distance"]) for r in rows], D.min(axis=1), rtol=1e-12)
    assert float(rows[1]["reference_distance"]) == pytest.approx(np.linalg.norm(Y[1] - res.target_V[10]))


def _write(path, text):
    path.write_text(text)
    return path


ERRORS = {
    "not a registration": lambda d, t: (["apply", str(t), str(d / "s.ply")], "not a registration folder"),
    "csv with 2 columns": lambda d, t: (["apply", str(d / "out"), str(_write(t / "a.csv", "1,2\n3,4\n"))],
                                        "a.csv:1: expected 3 fields"),
    "landmark with 5 fields": lambda d, t: (["apply", str(d / "out"), str(_write(t / "l.txt", "1 2 3 4 5\n"))],
                                            "l.txt:1: expected"),
    "landmark index out of range": lambda d, t: (["apply", str(d / "out"), str(_write(t / "l.txt", "99999\n"))],
                                                 "l.txt:1: source vertex 99999 is outside"),
    "points outside": lambda d, t: (["apply", str(d / "out"), str(_write(t / "o.csv", "100,100,100\n0,0,0\n"))],
                                    "points lie outside the rest cage"),
    "outside under inverse": lambda d, t: (["apply", str(d / "out"), str(_write(t / "o.csv", "100,100,100\n")),
                                            "--inverse"], "1 of 1 points lie outside the deformed cage"),
    "bad policy": lambda d, t: (["apply", str(d / "out"), str(d / "s.ply"), "--outside", "clamp"], "--outside"),
    "mls inverse": lambda d, t: (["apply", str(d / "out"), str(d / "s.ply"), "--outside", "mls", "--inverse"],
                                 "no exact inverse"),
    "missing input": lambda d, t: (["apply", str(d / "out"), str(t / "nope.ply")], "nope.ply: file not found"),
}


@pytest.mark.parametrize("case", list(ERRORS))
def test_errors_exit_2_with_one_line(case, saved, capsys, tmp_path):
    res, d = saved
    args, text = ERRORS[case](d, tmp_path)
    code, err, _ = run(args + ["-o", str(tmp_path / "o.ply" if args[2].endswith(".ply") else tmp_path / "r.csv")],
                       capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("error:") and text in err[0], err
    assert not (tmp_path / "o.ply").exists() and not (tmp_path / "r.csv").exists()


def test_api_rejects_a_wrong_shape(saved):
    res, _ = saved
    with pytest.raises(InputError, match=r"\(n, 3\)"):
        res.transform(np.zeros((4, 2)))


def test_per_vertex_maps_are_recomputed_from_the_written_files(saved):
    """distance: to the target, from the written deformed source; scaled_distortion: of the
    written deformed cage's tet holding the vertex, from the two written cages."""
    import meshio

    from bsi_icp import metrics
    from bsi_icp.mesh.embedding import locate
    from bsi_icp.mesh.tetmesh import TetMesh

    res, d = saved
    out = d / "out"
    D = load_surface(out / "s_deformed.ply", repair=False).V
    T = load_surface(d / "t.ply", repair=False)
    for name in ("s_deformed_maps.ply", "s_deformed_maps.vtu"):
        m = meshio.read(out / name)
        np.testing.assert_array_equal(m.points, D)
        # register measures against the target rounded to 2^-30 of the diagonal (unit-free frame)
        np.testing.assert_allclose(m.point_data["distance"], SurfaceIndex(T.V, T.F).query(D).dist,
                                   rtol=0, atol=2e-7 * np.linalg.norm(np.ptp(T.V, axis=0)))
        assert m.point_data["distance"].max() > 0
    rest, dfm = meshio.read(out / "cage_rest.vtu"), meshio.read(out / "cage_deformed.vtu")
    CT = rest.cells_dict["tetra"]
    scaled = metrics.tet_distortion(TetMesh(rest.points, CT).jacobians(dfm.points), res.scale)["scaled_isometric"]
    tet, _ = locate(rest.points, CT, apply_similarity(res.alignment, res.source_V))
    m = meshio.read(out / "s_deformed_maps.vtu")
    assert (tet >= 0).all() and np.array_equal(m.point_data["in_cage"], np.ones(len(tet), np.uint8))
    np.testing.assert_allclose(m.point_data["scaled_distortion"], scaled[tet], rtol=1e-9)
    assert len(np.unique(np.round(m.point_data["scaled_distortion"], 6))) > 5   # a field, not a constant
    ply = meshio.read(out / "s_deformed_maps.ply")
    np.testing.assert_array_equal(ply.point_data["quality"], ply.point_data["distance"])


DATA = Path(__file__).resolve().parents[2] / "shared" / "data" / "human"   # ../shared/data beside the repo


@pytest.mark.slow
@pytest.mark.skipif(not DATA.is_dir(), reason="../shared/data/human not present")
def test_jump_d03_landmarks_transferred_land_within_the_gt_error(tmp_path):
    """The landmark file's source vertices s mapped through the saved map land nearer to the
    target's vertex s (exact ground truth: shared connectivity) than the run's mean gt error."""
    import yaml

    cfg = yaml.safe_load((ROOT / "configs" / "register" / "body.yaml").read_text())
    cfg["landmarks"] = str(DATA / "jump_landmarks_d03.txt")
    res = register(DATA / "jump_source.obj", DATA / "jump_target_d03.obj", cfg, ground_truth="same-connectivity")
    res.save(tmp_path / "out")
    r = bsi_icp.load(tmp_path / "out")
    S = load_surface(DATA / "jump_source.obj", repair=False).V
    T = load_surface(DATA / "jump_target_d03.obj", repair=False).V
    s = np.loadtxt(DATA / "jump_landmarks_d03.txt", dtype=np.int64, ndmin=2)[:, 0]
    got = r.cage_map.forward(S[s], outside="mls")       # as register maps the vertices outside the cage
    np.testing.assert_allclose(got.points, res.deformed_V[s], atol=1e-12)
    mean = np.linalg.norm(got.points - T[s], axis=1).mean() / np.linalg.norm(np.ptp(T, axis=0))
    assert mean <= res.metrics["gt_mean"]
