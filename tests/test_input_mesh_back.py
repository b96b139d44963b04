"""The output is the input mesh deformed: a source with duplicate and unreferenced vertices
registers, comes back with its own vertices (in order) and faces, landmark indices are the
file's, the repairs are listed in metrics.json and printed once; a colour OBJ target registers."""

import json

import numpy as np
import pytest

from bsi_icp.cli import main
from bsi_icp.mesh.io import load_surface
from bsi_icp.mesh.shapes import demo_pair

FAST = {"align": "none", "cage": "enclosing", "cage_tets": 300, "iterations": 4, "rounds": 1, "k_max": 1.5,
        "delta": 0.1, "hks_eigenpairs": 20, "hks_times": 8, "solver": "clarabel", "landmark_weight": 50.0,
        "landmark_decay": 1.0}
LANDMARKS = [900, 5, 511]   # indices of the triangle soup's file, beyond its 162 distinct vertices


@pytest.fixture(scope="module")
def soup(tmp_path_factory):
    d = tmp_path_factory.mktemp("soup")
    SV, SF, TV, TF = demo_pair(seed=1, subdivisions=2)
    V = np.vstack([SV[SF].reshape(-1, 3), SV.mean(0)])     # every face its own corners + one unreferenced
    F = np.arange(len(SF) * 3).reshape(-1, 3)
    src = d / "soup.obj"
    src.write_text("".join(f"v {x!r} {y!r} {z!r}\n" for x, y, z in V.tolist()) + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in F))
    tgt = d / "target.obj"   # per-vertex colours
    tgt.write_text("".join(f"v {x!r} {y!r} {z!r} 0.8 0.2 {i / len(TV):.4f}\n" for i, (x, y, z) in enumerate(TV.tolist()))
                   + "".join(f"f {a + 1} {b + 1} {c + 1}\n" for a, b, c in TF))
    target_of = SF.ravel()   # file vertex j of the soup is vertex SF.ravel()[j] of the target
    lm = d / "lm.txt"
    lm.write_text("".join(f"{j} {target_of[j]}\n" for j in LANDMARKS))
    cfg = d / "cfg.yaml"
    cfg.write_text("".join(f"{k}: {v}\n" for k, v in FAST.items()))
    return dict(dir=d, src=src, tgt=tgt, lm=lm, cfg=cfg, V=V, F=F, TV=TV, target_of=target_of)


@pytest.fixture(scope="module")
def run(soup):
    import contextlib
    import io

    out = soup["dir"] / "out"
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), pytest.raises(SystemExit) as e:
        main(["register", str(soup["src"]), str(soup["tgt"]), "--config", str(soup["cfg"]),
              "--landmarks", str(soup["lm"]), "-o", str(out), "-q"])
    assert e.value.code in (0, None)
    return out, buf.getvalue()


def test_output_has_the_files_vertices_and_faces(soup, run):
    out, _ = run
    res = load_surface(out / "soup_deformed.obj", repair=False)
    assert res.file.V.shape == soup["V"].shape
    np.testing.assert_array_equal(res.file.F, soup["F"])
    # the faces' lines are the input's, word for word
    assert [ln for ln in (out / "soup_deformed.obj").read_text().splitlines() if ln.startswith("f")] == \
           [ln for ln in soup["src"].read_text().splitlines() if ln.startswith("f")]
    # copies of one vertex move together; the unreferenced vertex moved through the cage too
    D = res.file.V[:-1]
    key = np.unique(soup["V"][:-1], axis=0, return_inverse=True)[1].ravel()
    for g in range(key.max() + 1):
        group = D[key == g]
        assert np.ptp(group, axis=0).max() == 0.0
    assert not np.allclose(res.file.V[-1], soup["V"][-1])


def test_landmarks_are_file_indices_and_hit_their_vertices(soup, run):
    out, _ = run
    D = load_surface(out / "soup_deformed.obj", repair=False).file.V
    diag = np.linalg.norm(np.ptp(soup["TV"], axis=0))
    hit = np.linalg.norm(D[LANDMARKS] - soup["TV"][soup["target_of"][LANDMARKS]], axis=1) / diag
    before = np.linalg.norm(soup["V"][LANDMARKS] - soup["TV"][soup["target_of"][LANDMARKS]], axis=1) / diag
    assert (hit < 0.5 * before).all() and hit.max() < 0.03
    with np.load(out / "correspondences.npz") as z:   # in the repaired numbering internally
        s = load_surface(soup["src"])
        np.testing.assert_array_equal(s.V[z["lm_src"]], soup["V"][LANDMARKS])


def test_repairs_listed_in_metrics_and_printed_once(soup, run):
    out, printed = run
    m = json.loads((out / "metrics.json").read_text())
    text = " ".join(m["repairs"]["source"])
    assert "798 duplicate vertices" in text and "1 unreferenced" in text
    assert m["repairs"]["target"] == []
    assert printed.count("merged 798 duplicate vertices") == 1


def test_removed_vertex_as_landmark_is_refused(soup, tmp_path, capsys):
    lm = tmp_path / "lm.txt"
    lm.write_text(f"{len(soup['V']) - 1} 0\n")   # the unreferenced vertex: removed by the repair
    with pytest.raises(SystemExit) as e:
        main(["register", str(soup["src"]), str(soup["tgt"]), "--config", str(soup["cfg"]),
              "--landmarks", str(lm), "-o", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 2 and len(err) == 1 and "removed by the repair" in err[0] and "lm.txt" in err[0]
