"""``bsi-icp deform``: bad input gives one line and exit 2; a small fig2-like bar keeps its bounds,
and the per-tet arrays of deformed.vtu agree with an independent recomputation from its points."""

from __future__ import annotations

import json
import textwrap
from pathlib import Path

import meshio
import numpy as np
import pytest
import yaml
from scipy.spatial.transform import Rotation

from bsi_icp.cli import main
from bsi_icp.mesh.generate import bar

HANDLES = """\
handles:
  - select: {x_max: 1}
    fixed: true
  - select: {x_min: 9}
    rotate:
      - {axis: [1, 0, 0], degrees: 70}
      - {axis: [0, 1, 0], degrees: 45}
    translate: [-3, 0, 3]
"""


def write_config(tmp_path: Path, body: str, name: str = "cfg.yaml") -> Path:
    p = tmp_path / name
    p.write_text(textwrap.dedent(body))
    return p


def run_cli(args) -> int:
    with pytest.raises(SystemExit) as exc:
        main(list(map(str, args)))
    return exc.value.code


def expect_error(capsys, cfg: Path, tmp_path: Path, *words: str) -> str:
    code = run_cli(["deform", cfg, "-o", tmp_path / "out", "-q"])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("error: "), err
    for w in words:
        assert w.lower() in err.lower(), (w, err)
    return err


# ------------------------------------------------------------------------------ bad input
def test_missing_mesh(capsys, tmp_path):
    cfg = write_config(tmp_path, f"mesh: {tmp_path / 'nope.vtu'}\n" + HANDLES)
    expect_error(capsys, cfg, tmp_path, "nope.vtu", "not found")


def test_missing_config(capsys, tmp_path):
    expect_error(capsys, tmp_path / "absent.yaml", tmp_path, "absent.yaml", "not found")


def test_unreadable_mesh(capsys, tmp_path):
    (tmp_path / "garbage.vtu").write_text("this is not a vtu file\n")
    cfg = write_config(tmp_path, "mesh: garbage.vtu\n" + HANDLES)
    expect_error(capsys, cfg, tmp_path, "garbage.vtu", "cannot read")


@pytest.mark.parametrize("ext", ["stl", "obj"])
def test_surface_mesh_where_tets_are_needed(capsys, tmp_path, ext):
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], dtype=float)
    F = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])
    meshio.write(tmp_path / f"surf.{ext}", meshio.Mesh(V, [("triangle", F)]))
    cfg = write_config(tmp_path, f"mesh: surf.{ext}\n" + HANDLES)
    expect_error(capsys, cfg, tmp_path, f"surf.{ext}", "tetrahedral", "triangle")


def test_degenerate_tets(capsys, tmp_path):
    V, T = bar(4, 1, 1)
    V = np.vstack([V, [[1.0, 0.0, 0.0], [2.0, 0.0, 0.0], [3.0, 0.0, 0.0]]])  # collinear with a 4th
    n = len(V)
    T = np.vstack([T, [[n - 3, n - 2, n - 1, 0]]])  # points 0,(1,0,0),(2,0,0),(3,0,0): zero volume
    meshio.write(tmp_path / "flat.vtu", meshio.Mesh(V, [("tetra", T)]))
    cfg = write_config(tmp_path, "mesh: flat.vtu\n" + HANDLES.replace("x_min: 9", "x_min: 3.5"))
    expect_error(capsys, cfg, tmp_path, "degenerate", f"tet {len(T) - 1}")


@pytest.mark.parametrize("field,value,words", [
    ("energy", "arapp", ["energy", "arapp", "choose one of"]),
    ("space", "bdc", ["space", "bdc", "choose one of"]),
    ("k", "0.5", ["k", ">= 1", "0.5"]),
    ("solver", "gurobi", ["solver", "gurobi"]),
])
def test_bad_names_and_values(capsys, tmp_path, field, value, words):
    fields = {"energy": "arap", "space": "bcd", "k": "2", "solver": "clarabel", field: value}
    cfg = write_config(tmp_path, "mesh: {generator: bar, cells: [10, 2, 2]}\n" + HANDLES
                       + "".join(f"{k}: {v}\n" for k, v in fields.items()))
    err = expect_error(capsys, cfg, tmp_path, *words)
    if field != "solver":  # config-level errors name the file and line
        line = next(i + 1 for i, s in enumerate(cfg.read_text().splitlines()) if s.startswith(f"{field}:"))
        assert f"{cfg}:{line}: field {field}" in err, err


def test_handles_selecting_no_vertex(capsys, tmp_path):
    cfg = write_config(tmp_path, "mesh: {generator: bar, cells: [10, 2, 2]}\n"
                       + HANDLES.replace("x_min: 9", "x_min: 100"))
    expect_error(capsys, cfg, tmp_path, "handles[1]", "selects no vertex")


def test_unknown_field_names_file_line_field(capsys, tmp_path):
    cfg = write_config(tmp_path, "mesh: {generator: bar, cells: [10, 2, 2]}\n" + HANDLES
                       + "energy: arap\nmax_round: 3\n")
    line = len(cfg.read_text().splitlines())
    expect_error(capsys, cfg, tmp_path, f"{cfg}:{line}: field max_round", "extra")


def test_unknown_nested_field(capsys, tmp_path):
    cfg = write_config(tmp_path, "mesh: {generator: bar, cells: [10, 2, 2]}\n"
                       + HANDLES.replace("fixed: true", "fixd: true"))
    line = next(i + 1 for i, s in enumerate(cfg.read_text().splitlines()) if "fixd" in s)
    expect_error(capsys, cfg, tmp_path, f"{cfg}:{line}: field handles.0.fixd")


# ---------------------------------------------------------------------- a small fig2 bar
def reference_jacobians(V0, V1, T):
    """A_j = E_j D_j⁻¹ with edge matrices from vertex 0, straight from the definition."""
    D = np.transpose(V0[T[:, 1:]] - V0[T[:, :1]], (0, 2, 1))
    E = np.transpose(V1[T[:, 1:]] - V1[T[:, :1]], (0, 2, 1))
    return E @ np.linalg.inv(D)


@pytest.fixture(scope="module")
def small_bcd(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("bcd")
    cfg = write_config(tmp, "mesh: {generator: bar, cells: [10, 2, 2]}\n" + HANDLES
                       + "energy: arap\nspace: bcd\nk: 2\nsolver: clarabel\nmax_rounds: 5\neps: 1.0e-3\n")
    code = run_cli(["deform", cfg, "-o", tmp / "out", "-q"])
    assert code in (0, None)
    return tmp / "out"


def test_small_bar_bcd_bound_and_no_flip(small_bcd):
    rest, dfm = meshio.read(small_bcd / "rest.vtu"), meshio.read(small_bcd / "deformed.vtu")
    T = rest.cells_dict["tetra"]
    assert np.array_equal(T, dfm.cells_dict["tetra"])
    A = reference_jacobians(rest.points, dfm.points, T)
    sig = np.linalg.svd(A, compute_uv=False)
    assert np.all(np.linalg.det(A) > 0)
    assert np.max(sig[:, 0] / sig[:, 2]) <= 2 * (1 + 1e-6)
    # not the identity: the bound is active somewhere
    assert np.max(sig[:, 0] / sig[:, 2]) > 1.5


def test_small_bar_handles_are_met(small_bcd):
    V0 = meshio.read(small_bcd / "rest.vtu").points
    V1 = meshio.read(small_bcd / "deformed.vtu").points
    fixed = V0[:, 0] <= 1 + 1e-9
    assert np.allclose(V1[fixed], V0[fixed], atol=1e-6)
    moved = V0[:, 0] >= 9 - 1e-9
    R = Rotation.from_euler("xy", [70, 45], degrees=True).as_matrix()  # x first, then y (extrinsic)
    c = V0[moved].mean(0)
    assert np.allclose(V1[moved], (V0[moved] - c) @ R.T + c + [-3, 0, 3], atol=1e-6)


def test_small_bar_cell_arrays_match_points(small_bcd):
    rest, dfm = meshio.read(small_bcd / "rest.vtu"), meshio.read(small_bcd / "deformed.vtu")
    A = reference_jacobians(rest.points, dfm.points, rest.cells_dict["tetra"])
    sig = np.linalg.svd(A, compute_uv=False)
    cd = {k: v[0] for k, v in dfm.cell_data.items()}
    assert {"sigma_min", "sigma_max", "conformal", "isometric", "flipped", "det"} <= set(cd)
    np.testing.assert_allclose(cd["sigma_max"], sig[:, 0], rtol=1e-8)
    np.testing.assert_allclose(cd["sigma_min"], sig[:, 2], rtol=1e-8)
    np.testing.assert_allclose(cd["det"], np.linalg.det(A), rtol=1e-8)
    np.testing.assert_allclose(cd["conformal"], sig[:, 0] / sig[:, 2], rtol=1e-8)
    np.testing.assert_allclose(cd["isometric"], np.maximum(sig[:, 0], 1 / sig[:, 2]), rtol=1e-8)
    assert np.array_equal(cd["flipped"], (np.linalg.det(A) <= 0).astype(int))
    m = json.loads((small_bcd / "metrics.json").read_text())
    assert m["flipped"] == 0
    assert m["conformal_max"] == pytest.approx(float(np.max(sig[:, 0] / sig[:, 2])), rel=1e-8)
    assert m["rounds"] == len(json.loads((small_bcd / "history.json").read_text()))
    saved = yaml.safe_load((small_bcd / "config.yaml").read_text())
    assert saved["space"] == "bcd" and saved["k"] == 2


def test_small_bar_bsi_keeps_sigma_around_scale(tmp_path):
    # milder than the bcd case: on this thin bar phase I finds no bsi(√2) start for the 70°+45° twist
    mild = HANDLES.replace("      - {axis: [0, 1, 0], degrees: 45}\n", "").replace("[-3, 0, 3]", "[-2, 0, 2]")
    cfg = write_config(tmp_path, "mesh: {generator: bar, cells: [10, 2, 2]}\n" + mild
                       + "energy: arap\nspace: bsi\nk: 1.4142135623730951\nsolver: clarabel\n"
                         "max_rounds: 4\neps: 1.0e-3\n")
    assert run_cli(["deform", cfg, "-o", tmp_path / "out", "-q"]) in (0, None)
    out = tmp_path / "out"
    rest, dfm = meshio.read(out / "rest.vtu"), meshio.read(out / "deformed.vtu")
    sig = np.linalg.svd(reference_jacobians(rest.points, dfm.points, rest.cells_dict["tetra"]), compute_uv=False)
    s = json.loads((out / "metrics.json").read_text())["scale"]
    assert sig[:, 2].min() >= s / np.sqrt(2) * (1 - 1e-6)
    assert sig[:, 0].max() <= s * np.sqrt(2) * (1 + 1e-6)


# ---------------------------------------------------------------------------------- viz
def test_viz_boundary_and_png(tmp_path):
    from bsi_icp import viz
    from bsi_icp.mesh.tetmesh import boundary_face_owners

    V, T = bar(3, 2, 1)
    F, owner = boundary_face_owners(T, V)
    assert len(F) == 2 * 2 * (3 * 2 + 3 * 1 + 2 * 1)  # two triangles per boundary cell face
    n = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    assert np.all(np.sum(n * (V[F].mean(1) - V[T[owner]].mean(1)), axis=1) > 0)  # outward
    vals = np.linspace(1, 3, len(T))
    vals[0] = np.inf
    p = viz.render_tetmesh(V, T, vals, tmp_path / "m.png", title="t", label="conformal", vmin=1, vmax=3)
    img = __import__("matplotlib.image", fromlist=["imread"]).imread(p)
    assert img.shape[0] > 100 and img.shape[1] > 100 and np.ptp(img[..., :3]) > 0.3
    h = viz.histogram({"a": np.r_[1.0, 1.5, 2.0], "b": np.r_[1.2, 1.3, np.inf]}, tmp_path / "h.png")
    assert h.is_file() and h.stat().st_size > 1000


@pytest.mark.slow
def test_small_bar_eqc_below_bcd_and_lscm(tmp_path):
    """eqc's τ-loop on the small bar ends at or below bcd(2)'s and lscm's maximal distortion."""
    base = "mesh: {generator: bar, cells: [10, 2, 2]}\n" + HANDLES + "solver: clarabel\neps: 1.0e-3\n"
    conf = {}
    for name, extra in {"eqc": "energy: eqc\nmax_rounds: 15\n", "lscm": "energy: lscm\nmax_rounds: 10\n",
                        "bcd": "energy: arap\nspace: bcd\nk: 2\nmax_rounds: 5\n"}.items():
        cfg = write_config(tmp_path, base + extra, f"{name}.yaml")
        assert run_cli(["deform", cfg, "-o", tmp_path / name, "-q"]) in (0, None)
        rest, dfm = meshio.read(tmp_path / name / "rest.vtu"), meshio.read(tmp_path / name / "deformed.vtu")
        sig = np.linalg.svd(reference_jacobians(rest.points, dfm.points, rest.cells_dict["tetra"]),
                            compute_uv=False)
        conf[name] = sig[:, 0] / sig[:, 2]
    assert conf["eqc"].max() <= (1 + 1e-3) * conf["bcd"].max()
    assert conf["eqc"].max() < 0.95 * conf["lscm"].max()
    hist = json.loads((tmp_path / "eqc" / "history.json").read_text())
    assert hist[0]["eqc"]["k"] == 50
    best = [h["eqc"]["hi"] for h in hist]
    assert best == sorted(best, reverse=True) and conf["eqc"].max() == pytest.approx(best[-1], rel=1e-6)


# ---------------------------------------------------------------------- Ctrl-C
BAR = "mesh: {generator: bar, cells: [10, 2, 2]}\n" + HANDLES + "solver: clarabel\n"


@pytest.mark.parametrize("kind, body, completed", [
    ("rounds", "energy: arap\nspace: bcd\nk: 2\neps: 1.0e-6\nmax_rounds: {n}\n", 2),
    ("outer iterations", "energy: eqc\nmax_rounds: 3\neps: 1.0e-3\neqc_max_outer: {n}\n", 1)])
def test_ctrl_c_writes_the_map_reached_and_exits_130(kind, body, completed, tmp_path, interrupt_call, capsys):
    import bsi_icp.sv.algorithm as alg

    ref_cfg = write_config(tmp_path, BAR + body.format(n=completed), "ref.yaml")
    assert run_cli(["deform", ref_cfg, "-o", tmp_path / "ref", "-q"]) in (0, None)
    # interrupt the first round after `completed` rounds (eqc: after that many outer iterations)
    interrupt_call(alg, "_round", completed if kind == "rounds" else _eqc_rounds(tmp_path / "ref"))
    cfg = write_config(tmp_path, BAR + body.format(n=20), "cfg.yaml")
    capsys.readouterr()
    assert run_cli(["deform", cfg, "-o", tmp_path / "out", "-q"]) == 130
    assert f"interrupted: the outputs are the map after {completed} completed {kind}" in capsys.readouterr().err
    m = json.loads((tmp_path / "out" / "metrics.json").read_text())
    assert m["interrupted"] is True and m["rounds"] == completed and m["flipped"] == 0
    ref = meshio.read(tmp_path / "ref" / "deformed.vtu").points
    assert np.allclose(meshio.read(tmp_path / "out" / "deformed.vtu").points, ref, atol=1e-9)
    assert json.loads((tmp_path / "ref" / "metrics.json").read_text())["interrupted"] is False


def _eqc_rounds(out: Path) -> int:
    """Algorithm 2 rounds of the eqc run written in ``out`` (all its outer iterations)."""
    return int(json.loads((out / "metrics.json").read_text())["inner_rounds"])
