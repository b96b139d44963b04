"""`bsi-icp register` turns every bad input into one line on stderr and exit code 2."""

import numpy as np
import pytest

from bsi_icp.cli import main
from bsi_icp.mesh.io import save_surface
from bsi_icp.mesh.shapes import icosphere


def run(args, capsys):
    with pytest.raises(SystemExit) as exc:
        main(args)
    err = capsys.readouterr().err.strip().splitlines()
    return exc.value.code, err


@pytest.fixture
def good(tmp_path):
    V, F = icosphere(2)
    save_surface(tmp_path / "good.ply", V, F)
    return tmp_path / "good.ply"


def write_off(path, V, F):
    lines = ["OFF", f"{len(V)} {len(F)} 0"] + [" ".join(map(str, v)) for v in V] + \
            [f"3 {' '.join(map(str, f))}" for f in F]
    path.write_text("\n".join(lines) + "\n")
    return path


def write_text(path, text):
    path.write_text(text)
    return path


CASES = {
    "missing": lambda d: d / "nope.obj",
    "unknown format": lambda d: write_text(d / "mesh.abc", "x"),
    "empty": lambda d: write_off(d / "empty.off", np.zeros((0, 3)), np.zeros((0, 3), int)),
    "nan": lambda d: write_off(d / "nan.off", np.array([[0, 0, 0], [1, 0, 0], [0, float("nan"), 0]]), np.array([[0, 1, 2]])),
    "face index": lambda d: write_off(d / "idx.off", np.eye(3), np.array([[0, 1, 7]])),
}


@pytest.mark.parametrize("case", list(CASES))
def test_bad_source_exits_2_with_one_line(case, good, tmp_path, capsys):
    bad = CASES[case](tmp_path)
    code, err = run(["register", str(bad), str(good), "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code == 2
    assert len(err) == 1 and err[0].startswith("error:") and str(bad.name) in err[0]
    assert not (tmp_path / "out" / "metrics.json").exists()


def test_interior_cage_of_open_surface_is_refused(good, tmp_path, capsys):
    V, F = icosphere(2)
    keep = V[F].mean(1)[:, 2] < 0.5  # cut a cap off: an open surface
    save_surface(tmp_path / "open.ply", V, F[keep])
    code, err = run(["register", str(tmp_path / "open.ply"), str(good), "--cage", "interior",
                     "--align", "none", "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code == 2 and "open" in err[0] and "enclosing" in err[0]


def test_unknown_config_field_names_file_line_field(good, tmp_path, capsys):
    cfg = tmp_path / "c.yaml"
    cfg.write_text("method: bsi\nk_maxx: 2\n")
    code, err = run(["register", str(good), str(good), "--config", str(cfg), "-q"], capsys)
    assert code == 2 and f"{cfg}:2" in err[0] and "k_maxx" in err[0]


@pytest.mark.parametrize("opt", [["--cage", "bogus"], ["--k-max", "0.5"]])
def test_bad_option_value_exits_2_with_one_line(opt, good, tmp_path, capsys):
    code, err = run(["register", str(good), str(good), *opt, "-o", str(tmp_path / "out"), "-q"], capsys)
    assert code == 2 and len(err) == 1 and err[0].startswith("error:") and opt[0].lstrip("-").replace("-", "_") in err[0]


@pytest.mark.parametrize("command", [["register", "{good}", "{good}"], ["demo"],
                                     ["deform", "{root}/configs/paper/fig2_a_arap.yaml"],
                                     ["rotations", "figures"]])
def test_unwritable_output_folder_is_refused_before_the_work(command, good, tmp_path, capsys, monkeypatch):
    """A result that could not be written would be lost: the folder is checked first."""
    from pathlib import Path

    import bsi_icp.deform as deform
    import bsi_icp.registration.api as api
    import bsi_icp.registration.demo as demo
    import bsi_icp.rotations as rotations

    def never(*a, **k):
        raise AssertionError("the work started before the output folder was checked")

    monkeypatch.setattr(api, "register", never)
    monkeypatch.setattr(demo, "run_demo", never)
    monkeypatch.setattr(deform, "deform", never)
    monkeypatch.setattr(rotations, "karcher_mean", never)
    (tmp_path / "file").write_text("x")
    root = Path(__file__).resolve().parents[1]
    args = [a.format(good=good, root=root) for a in command]
    code, err = run([*args, "-o", str(tmp_path / "file" / "out"), "-q"] if command[0] != "rotations"
                    else [*args, "-o", str(tmp_path / "file" / "out")], capsys)
    assert code == 2 and len(err) == 1
    assert err[0].startswith("error:") and "file is a file, not a folder" in err[0] and "-o/--out" in err[0]


def test_the_stages_before_the_loop_are_reported_with_the_progress_bar(tmp_path, capsys):
    import yaml

    from bsi_icp.mesh.shapes import bend, blob

    V, F = blob(subdivisions=3)
    save_surface(tmp_path / "s.ply", V, F)
    save_surface(tmp_path / "t.ply", bend(V, curvature=0.3), F)
    cfg = {"iterations": 3, "fine_iterations": 1, "cage_tets": 600, "hks_eigenpairs": 20, "auto_vertices": 300,
           "auto_landmarks": 30}
    (tmp_path / "c.yaml").write_text(yaml.safe_dump(cfg))
    args = ["register", str(tmp_path / "s.ply"), str(tmp_path / "t.ply"), "--config", str(tmp_path / "c.yaml")]
    with pytest.raises(SystemExit) as exc:
        main(args + ["-o", str(tmp_path / "out")])
    assert exc.value.code == 0
    err = capsys.readouterr().err
    for line in ("automatic correspondences", "landmarks", "alignment (similarity, then short bounded runs",
                 "start: ", "cage: solid, "):
        assert line in err, err
    with pytest.raises(SystemExit):
        main(args + ["-o", str(tmp_path / "quiet"), "-q"])
    assert "cage: " not in capsys.readouterr().err
