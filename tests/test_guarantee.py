"""The guarantee on the default path (`active`, then `register` through the CLI), recomputed
here from the written files: every tet injective, max(σ1/s, s/σ3) ≤ k and binding, every
source vertex in a certified tet, no fold; a forced uncertified round exits 3."""

from __future__ import annotations

import json
from pathlib import Path
import textwrap

import meshio
import numpy as np
import pytest

from bsi_icp.cli import main
from bsi_icp.mesh import folds, intersections
from bsi_icp.mesh.io import load_surface, save_surface
from bsi_icp.mesh.shapes import blob, demo_pair, icosphere
from bsi_icp.mesh.solid_cage import solid_cage


def run_cli(args, capsys=None):
    with pytest.raises(SystemExit) as exc:
        main(list(map(str, args)))
    return exc.value.code


def jacobians(V0, V1, T):
    """A_j = E_j D_j⁻¹ from the edge matrices, straight from the definition."""
    D = np.transpose(V0[T[:, 1:]] - V0[T[:, :1]], (0, 2, 1))
    E = np.transpose(V1[T[:, 1:]] - V1[T[:, :1]], (0, 2, 1))
    return E @ np.linalg.inv(D)


def barycentric_in(CV, CT, P):
    """For each point the tet containing it (−1: none) and its barycentrics, by brute force."""
    X = CV[CT]
    D = np.transpose(X[:, 1:] - X[:, :1], (0, 2, 1))
    lam = np.einsum("mab,pmb->pma", np.linalg.inv(D), P[:, None, :] - X[None, :, 0])
    lam = np.concatenate([1 - lam.sum(2, keepdims=True), lam], axis=2)
    best = np.argmax(lam.min(2), axis=1)
    ok = lam.min(2)[np.arange(len(P)), best] >= -1e-9
    return np.where(ok, best, -1), lam[np.arange(len(P)), best]


# ------------------------------------------------------------------ measures
def test_rotation_folds_nothing_and_reverses_normals():
    V, F = icosphere(2)
    R = np.diag([1.0, -1.0, -1.0])  # 180° about x
    assert folds.surface_folds(V, V @ R.T, F) == 0
    from bsi_icp.metrics import triangle_flips
    assert triangle_flips(V, V @ R.T, F).sum() > len(F) // 3


def test_a_vertex_dragged_past_its_ring_folds_and_a_dimple_does_not():
    V, F = icosphere(3)
    i = int(np.argmax(V[:, 2]))
    j = int(F[(F == i).any(1)][0][F[(F == i).any(1)][0] != i][0])   # a neighbour of i
    dimple = V.copy()
    dimple[i] *= 0.9   # a dent: its triangles turn together with their neighbours
    assert folds.surface_folds(V, dimple, F) == 0
    drag = V.copy()
    drag[i] = V[i] + 2.5 * (V[j] - V[i])   # past the neighbour: the fan overlaps itself
    mask = folds.new_folds(V, drag, F)
    fan = (F == i).any(1)
    assert mask.sum() > 0 and fan[mask].all()
    assert folds.surface_folds(V, V, F) == 0


def test_one_measure_gives_the_folds_and_the_reversals_of_the_separate_tests():
    """FoldCounter.measure (one cross product per triangle) against folds.new_folds and
    metrics.triangle_flips, on maps that fold, turn and collapse triangles."""
    from bsi_icp.metrics import triangle_flips

    V, F = icosphere(3)
    counter = folds.FoldCounter(V, F)
    i = int(np.argmax(V[:, 2]))
    j = int(F[(F == i).any(1)][0][F[(F == i).any(1)][0] != i][0])
    drag = V.copy()
    drag[i] = V[i] + 2.5 * (V[j] - V[i])
    flat = V * np.array([1.0, 1.0, 0.0])   # collapsed: zero normals on the sides
    for V1 in (V, V @ np.diag([1.0, -1.0, -1.0]).T, drag, flat):
        new, rev = counter.measure(V1)
        np.testing.assert_array_equal(new, folds.new_folds(V, V1, F))
        np.testing.assert_array_equal(rev, triangle_flips(V, V1, F))
    assert counter.measure(drag)[0].any() and counter.measure(V @ np.diag([1.0, -1.0, -1.0]).T)[1].any()


def test_new_self_intersections():
    V, F = icosphere(2)
    assert intersections.self_intersections_new(V, V, F) == 0
    W = V.copy()
    W[int(np.argmax(V[:, 2]))] = [0, 0, -1.3]   # through the other side
    assert intersections.self_intersections_new(V, W, F) > 0
    assert intersections.self_intersections_new(W, W, F) == 0


def test_solid_cage_contains_every_vertex_and_is_positive():
    V, F = blob(3)
    CV, CT = solid_cage(V, F, target_tets=600)
    assert 400 <= len(CT) <= 800
    tet, _ = barycentric_in(CV, CT, V)
    assert (tet >= 0).all()
    assert np.all(np.linalg.det(np.transpose(CV[CT[:, 1:]] - CV[CT[:, :1]], (0, 2, 1))) > 0)


# ------------------------------------------------------------------ active (deform)
BAR = """\
mesh: {generator: bar, cells: [10, 2, 2]}
handles:
  - select: {x_max: 1}
    fixed: true
  - select: {x_min: 9}
    rotate:
      - {axis: [1, 0, 0], degrees: 70}
    translate: [-2, 0, 2]
hard: false
energy: arap
space: bsi
k: 1.2
max_rounds: 4
eps: 1.0e-3
"""


def test_active_bsi_bound_holds_and_binds(tmp_path, capsys):
    (tmp_path / "cfg.yaml").write_text(textwrap.dedent(BAR))
    assert run_cli(["deform", tmp_path / "cfg.yaml", "-o", tmp_path / "out", "-q"]) in (0, None)
    out = tmp_path / "out"
    assert "certified: 0 flipped tets, scaled distortion" in capsys.readouterr().out
    rest, dfm = meshio.read(out / "rest.vtu"), meshio.read(out / "deformed.vtu")
    A = jacobians(rest.points, dfm.points, rest.cells_dict["tetra"])
    sig = np.linalg.svd(A, compute_uv=False)
    m = json.loads((out / "metrics.json").read_text())
    s, k = m["scale"], 1.2
    assert m["solver"] == "active" and m["certified"] is True
    assert np.all(np.linalg.det(A) > 0)
    dist = np.maximum(sig[:, 0] / s, s / sig[:, 2])
    assert dist.max() <= k * (1 + 1e-6)
    assert dist.max() >= k - 1e-3   # the bound binds


# ------------------------------------------------------------------ register (CLI)
@pytest.fixture(scope="module")
def pair(tmp_path_factory):
    d = tmp_path_factory.mktemp("pair")
    SV, F, TV, TF = demo_pair(0, subdivisions=3)
    save_surface(d / "src.ply", SV, F)
    save_surface(d / "tgt.ply", TV, TF)
    return d


ARGS = ["--cage-tets", "300", "--iterations", "2", "--ground-truth", "same-connectivity", "-q"]


@pytest.fixture(scope="module")
def registered(pair):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        code = run_cli(["register", pair / "src.ply", pair / "tgt.ply", "-o", pair / "out", *ARGS])
    assert code in (0, None)
    return pair / "out", buf.getvalue()


def test_register_certificate_recomputed_from_files(registered, pair):
    out, _ = registered
    m = json.loads((out / "metrics.json").read_text())
    rest, dfm = meshio.read(out / "cage_rest.vtu"), meshio.read(out / "cage_deformed.vtu")
    T = rest.cells_dict["tetra"]
    A = jacobians(rest.points, dfm.points, T)
    sig = np.linalg.svd(A, compute_uv=False)
    s, k = m["scale"], m["k_final"]
    dist = np.maximum(sig[:, 0] / s, s / sig[:, 2])
    assert np.all(np.linalg.det(A) > 0)
    assert dist.max() <= k * (1 + 1e-6)
    assert dist.max() >= k - 1e-3            # binds at the last iteration's k
    # coverage: every source vertex in a tet of the source-frame cage, deformed as that tet maps it
    S = load_surface(pair / "src.ply")
    D = load_surface(out / "src_deformed.ply")
    src_cage = meshio.read(out / "cage_source.vtu")
    tet, lam = barycentric_in(src_cage.points, T, S.V)
    assert (tet >= 0).all()
    img = np.einsum("pk,pkd->pd", lam, dfm.points[T[tet]])
    assert np.abs(img - D.V).max() <= 1e-6 * np.linalg.norm(np.ptp(D.V, 0))
    assert folds.surface_folds(S.V, D.V, S.F) == 0
    assert m["certified"] is True and m["coverage"] == 1.0 and m["surface_folds"] == 0
    assert m["self_intersections_new"] == intersections.self_intersections_new(S.V, D.V, S.F)


def test_register_prints_the_certificate(registered):
    cert = [ln for ln in registered[1].splitlines() if ln.startswith("certified:")]
    assert len(cert) == 1 and "0 flipped tets" in cert[0] and "coverage 100 %" in cert[0] and "0 folds" in cert[0]


def test_forced_uncertified_round_exits_3(pair, monkeypatch, capsys):
    import dataclasses

    import bsi_icp.registration.icp as icp

    real = icp.algorithm2

    def uncertified(*a, **k):   # every round's certificate fails (after the exact re-solve)
        res = real(*a, **k)
        res.certificate = dataclasses.replace(res.certificate, upper=1.0)
        return res

    monkeypatch.setattr(icp, "algorithm2", uncertified)
    out = pair / "bad"
    code = run_cli(["register", pair / "src.ply", pair / "tgt.ply", "-o", out, *ARGS])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 3
    assert len(err) == 1 and err[0].startswith("error: no certified map") and "certified: false" in err[0]
    m = json.loads((out / "metrics.json").read_text())
    assert m["certified"] is False and "solver did not certify" in m["certified_reason"]
    assert (out / "src_deformed.ply").exists()


def test_outside_vertices_need_extrapolate(pair, capsys):
    (pair / "interior.yaml").write_text("cage: interior\ncage_method: voxel\ncage_tets: 300\niterations: 4\n")
    code = run_cli(["register", pair / "src.ply", pair / "tgt.ply", "-o", pair / "int", "--config",
                    pair / "interior.yaml", "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "extrapolate" in err[0]


def test_per_tet_bounds_hold_and_bind_where_tightened():
    """Space.k_tet: the tets given a tighter bound stay within it (and reach it, since the twist
    pushes them), the others within the global k."""
    from bsi_icp import metrics
    from bsi_icp.sv import problem as pb
    from bsi_icp.sv.algorithm import algorithm2
    from bsi_icp.sv.solvers import get_solver
    from bsi_icp.sv.spaces import Space
    from step_cases import twisted_bar

    mesh, h = twisted_bar()
    k = 1.8
    tight = np.zeros(mesh.m, bool)
    tight[: mesh.m // 4] = True                          # the held quarter of the bar
    k_tet = np.where(tight, 1.3, np.inf)
    tmpl = pb.build(mesh, "aaap", Space("bsi", k, k_tet=k_tet), h)
    res = algorithm2(tmpl.round, tmpl.initial_x(mesh.V), get_solver("active"), max_rounds=8, eps=0.0)
    s = float(res.x[tmpl.layout.names["s"]][0])
    d = metrics.tet_distortion(mesh.jacobians(tmpl.U(res.x)), s)["scaled_isometric"]
    assert d[tight].max() <= 1.3 * (1 + 1e-6) and d[~tight].max() <= k * (1 + 1e-6)
    assert d[tight].max() >= 1.3 * (1 - 1e-2)            # binds
    assert d[~tight].max() > 1.3 * 1.05                  # the others use the looser bound
    with pytest.raises(Exception):
        Space("bsi", k, k_tet=np.array([0.5]))


@pytest.mark.slow
@pytest.mark.skipif(not (Path(__file__).resolve().parents[2] / "shared" / "data" / "human").exists(),
                    reason="shared data absent")
def test_fold_repair_removes_the_folds_of_a_body_registration():
    """configs/register/body.yaml on jump → s005: the loop ends with a crease folded; the
    repair rounds tighten the bound on the tets under it until no fold is left."""
    import yaml

    from bsi_icp.registration.api import register

    root = Path(__file__).resolve().parents[1]
    data = root.parent / "shared" / "data" / "human"
    cfg = dict(yaml.safe_load((root / "configs" / "register" / "body.yaml").read_text()),
               landmarks=str(data / "jump_landmarks_s005.txt"))
    res = register(data / "jump_source.obj", data / "jump_target_s005.obj", cfg, ground_truth="same-connectivity")
    loop = [e for e in res.history if "fold_repair" not in e]
    assert loop[-1]["surface_folds"] > 0 and res.metrics["fold_repair_rounds"] > 0
    assert res.metrics["surface_folds"] == 0 and res.metrics["certified"]
    assert res.metrics["scaled_isometric_max"] <= cfg["k_max"] * (1 + 1e-6)
    off = dict(cfg, fold_repair=0)
    assert register(data / "jump_source.obj", data / "jump_target_s005.obj", off).metrics["surface_folds"] > 0


def _folded_written(V, F):
    """Triangles whose unit normal has n_t · Σ n_u ≤ 0 over its edge-neighbours, computed here
    from the arrays alone (not by bsi_icp.mesh.folds)."""
    N = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    N = N / np.maximum(np.linalg.norm(N, axis=1, keepdims=True), 1e-300)
    edges = {}
    for t, f in enumerate(F.tolist()):
        for a, b in ((f[0], f[1]), (f[1], f[2]), (f[2], f[0])):
            edges.setdefault((min(a, b), max(a, b)), []).append(t)
    S = np.zeros_like(N)
    for ts in edges.values():
        for i in ts:
            for j in ts:
                if i != j:
                    S[i] += N[j]
    return np.einsum("ij,ij->i", N, S) <= 0


@pytest.mark.slow
@pytest.mark.skipif(not (Path(__file__).resolve().parents[2] / "shared" / "data" / "teeth").exists(),
                    reason="shared data absent")
def test_anatomical_preset_leaves_no_fold_on_teeth(tmp_path):
    """configs/register/anatomical.yaml on teeth j02 → j01 (the pair with the most folds): the
    written deformed crown has no new fold, recomputed from the files, at fit RMS ≤ 1 %; the old
    preset's light aaap term without fold repair folds it (the measure binds)."""
    import trimesh
    import yaml

    from bsi_icp.registration.api import register

    root = Path(__file__).resolve().parents[1]
    data = root.parent / "shared" / "data" / "teeth"
    cfg = yaml.safe_load((root / "configs" / "register" / "anatomical.yaml").read_text())
    src, tgt = data / "j02.off", data / "j01.off"
    register(src, tgt, cfg).save(tmp_path / "out")
    S = trimesh.load(src, process=False)
    D = trimesh.load(tmp_path / "out" / "j02_deformed.off", process=False)
    F = np.asarray(S.faces)
    new = _folded_written(np.asarray(D.vertices), F) & ~_folded_written(np.asarray(S.vertices), F)
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert new.sum() == 0 and m["certified"] and m["fit_rms"] <= 0.01
    old = register(src, tgt, dict(cfg, lambda_smooth=1e-6, fold_repair=0))
    assert old.metrics["surface_folds"] > 0
