"""mesh.io: formats, validation messages, repairs, vertex order, tet meshes, atomic writes."""

from pathlib import Path

import numpy as np
import pytest

from bsi_icp.errors import BsiIcpError, InputError, MeshError
from bsi_icp.mesh.io import load_surface, load_tetmesh, mesh_defects, save_surface, save_tetmesh

DATA = Path(__file__).resolve().parents[2] / "shared" / "data"  # ../shared/data beside the repo


def _mesh():
    rng = np.random.default_rng(1)
    V = rng.random((6, 3))
    F = np.array([[0, 1, 2], [1, 3, 2], [3, 4, 5], [0, 2, 3]])
    return V, F


@pytest.mark.parametrize("ext", ["ply", "obj", "off", "stl", "vtk", "vtu"])
def test_roundtrip_keeps_vertices_and_faces(tmp_path, ext):
    V, F = _mesh()
    p = save_surface(tmp_path / f"m.{ext}", V, F)
    s = load_surface(p)
    assert s.repairs == [] and not s.is_point_cloud
    if ext == "stl":  # STL stores triangle soups; compare the triangles' coordinates
        assert np.allclose(np.sort(s.V[s.F].reshape(-1, 9), 0), np.sort(V[F].reshape(-1, 9), 0), atol=1e-6)
    else:
        tol = 1e-6 if ext in ("ply",) else 1e-12
        np.testing.assert_allclose(s.V, V, atol=tol)
        np.testing.assert_array_equal(s.F, F)
    assert [q.name for q in tmp_path.iterdir()] == [f"m.{ext}"]  # no temp file left


@pytest.mark.parametrize("ext", ["ply", "xyz", "obj"])
def test_point_cloud(tmp_path, ext):
    V, _ = _mesh()
    s = load_surface(save_surface(tmp_path / f"c.{ext}", V, None))
    assert s.is_point_cloud and s.F.shape == (0, 3)
    np.testing.assert_allclose(s.V, V, atol=1e-6)
    with pytest.raises(MeshError, match="no faces"):
        load_surface(tmp_path / f"c.{ext}", allow_point_cloud=False)


def _canonical(F):
    """Each triangle rotated to start at its smallest index (orientation kept), rows sorted."""
    F = np.asarray(F)
    r = np.argmin(F, axis=1)
    G = np.stack([F[np.arange(len(F)), (r + k) % 3] for k in range(3)], axis=1)
    return G[np.lexsort(G.T[::-1])]


def test_quads_are_triangulated(tmp_path):
    p = tmp_path / "q.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n")
    s = load_surface(p)
    np.testing.assert_array_equal(_canonical(s.F), [[0, 1, 2], [0, 2, 3]])
    assert any("triangulated 1 face lines" in r for r in s.repairs)


BAD = {
    "missing": (None, InputError, "file not found"),
    "x.foo": ("hello\n", InputError, "unknown surface format"),
    "garbage.ply": ("hello\n", InputError, "cannot read as PLY"),
    "empty.off": ("OFF\n0 0 0\n", MeshError, "empty mesh"),
    "empty.obj": ("# nothing\n", MeshError, "empty mesh"),
    "empty.ply": ("ply\nformat ascii 1.0\nelement vertex 0\nelement face 0\n"
                  "property list uchar int vertex_indices\nend_header\n", MeshError, "empty mesh"),
    "nan.off": ("OFF\n3 1 0\n0 0 0\nnan 1 0\n0 0 1\n3 0 1 2\n", MeshError, "NaN or infinite"),
    "inf.obj": ("v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n", MeshError, "vertex 1"),
    "past.off": ("OFF\n3 1 0\n0 0 0\n1 1 0\n0 0 1\n3 0 1 5\n", MeshError, "indexes past the vertex list"),
    "past.obj": ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n", MeshError, "face 0"),
}


@pytest.mark.parametrize("name", sorted(BAD))
def test_bad_inputs_name_file_and_problem(tmp_path, name):
    text, exc, msg = BAD[name]
    p = tmp_path / name
    if text is not None:
        p.write_text(text)
    with pytest.raises(exc, match=msg) as e:
        load_surface(p)
    assert name in str(e.value) and e.value.exit_code == 2 and isinstance(e.value, BsiIcpError)


def test_repairs_are_reported_and_fix_defects(tmp_path):
    V, F = _mesh()
    V = np.vstack([V, V[2], [[9, 9, 9]]])                  # 6: duplicate of 2, 7: unreferenced
    F = np.vstack([F, [[6, 1, 0]], [[0, 1, 2]], [[0, 0, 1]]])  # dup vertex face, dup face, zero area
    p = save_surface(tmp_path / "d.obj", V, F)
    d = mesh_defects(V, F)
    assert d["duplicate_vertices"] == 1 and d["unreferenced_vertices"] == 1 and d["zero_area_faces"] == 1
    s = load_surface(p)
    text = " ".join(s.repairs)
    for word in ("duplicate vertices", "unreferenced", "zero-area"):
        assert word in text
    assert not any(mesh_defects(s.V, s.F).values())
    np.testing.assert_allclose(s.V, V[s.vertex_map])


def test_defect_counts_match_a_direct_count():
    """mesh_defects' row counts against np.unique on meshes with planted repeats: duplicate
    vertices and faces, and edges in three or four faces."""
    rng = np.random.default_rng(3)
    for _ in range(20):
        V = rng.integers(0, 3, size=(30, 3)).astype(float)   # a coarse lattice: coordinates repeat
        F = rng.integers(0, 30, size=(60, 3))
        F = np.vstack([F, F[rng.integers(0, 60, 5)][:, ::-1]])   # duplicate faces, reversed
        d = mesh_defects(V, F)
        ref = np.unique(F)
        E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        assert d["duplicate_vertices"] == len(ref) - len(np.unique(V[ref], axis=0))
        assert d["duplicate_faces"] == len(F) - len(np.unique(np.sort(F, axis=1), axis=0)) >= 1
        assert d["non_manifold_edges"] == int((np.unique(E, axis=0, return_counts=True)[1] > 2).sum()) >= 1
        assert d["unreferenced_vertices"] == 30 - len(ref)


def test_non_manifold_edge_repaired(tmp_path):
    V = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1.0]])
    F = np.array([[0, 1, 2], [1, 0, 3], [0, 1, 4]])  # edge 0-1 in three faces
    s = load_surface(save_surface(tmp_path / "n.off", V, F))
    assert any("non-manifold" in r for r in s.repairs)
    assert mesh_defects(s.V, s.F)["non_manifold_edges"] == 0


@pytest.mark.skipif(not (DATA / "human").exists(), reason="shared data absent")
def test_human_loads_in_file_order():
    for name in ("test_source", "test_target"):
        s = load_surface(DATA / "human" / f"{name}.obj")
        assert s.V.shape == (10002, 3) and s.repairs == []
        first = [float(x) for x in next(line for line in open(DATA / "human" / f"{name}.obj")
                                        if line.startswith("v ")).split()[1:4]]
        np.testing.assert_allclose(s.V[0], first)


def test_tetmesh_roundtrip_and_surface_only_error(tmp_path):
    from bsi_icp.mesh.generate import box

    V, T = box(2, 1, 1)
    p = save_tetmesh(tmp_path / "c.vtu", V, T, {"sigma": np.arange(len(T), dtype=float)})
    V2, T2 = load_tetmesh(p)
    np.testing.assert_allclose(V2, V)
    np.testing.assert_array_equal(T2, T)
    Vs, Fs = _mesh()
    save_surface(tmp_path / "s.vtu", Vs, Fs)
    with pytest.raises(MeshError, match="no tetrahedra"):
        load_tetmesh(tmp_path / "s.vtu")
    with pytest.raises(InputError, match="unknown tet mesh format"):
        load_tetmesh(save_surface(tmp_path / "s.obj", Vs, Fs))
    with pytest.raises(MeshError, match="volume cells"):
        load_surface(p)


PLAIN_OBJ = (b"# comment\r\nmtllib m.mtl\no body\ns off\nv 0 0 0 1 0 0\r\nv 1.5e0 0 0 0 1 0\nv 0 1 -0.0 0 0 1\n"
             b"v .5 .5 1. 1 1 1\nvt 0 0\nvn 0 0 1\nf 1/1/1 2/1/1 3/1/1\r\nf 1/1/1 3/1/1 4/1/1 \nf 2/1/1 4/1/1 3/1/1\n")


def test_a_plain_obj_reads_as_trimesh_reads_it_without_importing_trimesh(tmp_path):
    import subprocess
    import sys

    from bsi_icp.mesh import io

    p = tmp_path / "plain.obj"
    p.write_bytes(PLAIN_OBJ)
    fast, ref = io._read_plain_obj(PLAIN_OBJ), io._read_trimesh(p, "obj", PLAIN_OBJ)
    assert fast is not None
    for a, b in zip(fast, ref):
        np.testing.assert_array_equal(a, b)
        assert a.dtype == b.dtype
    code = ("import sys; from bsi_icp.mesh.io import load_surface; s = load_surface(sys.argv[1]); "
            "print(len(s.V), len(s.F), 'trimesh' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code, str(p)], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["4", "3", "False"]
    # indented lines are statements too (trimesh skips an indented v line)
    V, F = io._read_plain_obj(b"  v 0 0 0\n\tv 1 0 0\nv 0 1 0\n f 1 2 3\n")
    np.testing.assert_array_equal(V, [[0, 0, 0], [1, 0, 0], [0, 1, 0]])
    np.testing.assert_array_equal(F, [[0, 1, 2]])


@pytest.mark.parametrize("text", [b"v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n",   # a quad
                                  b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\n",          # relative indices
                                  b"v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 4\n",             # past the list
                                  b"v 0 0 0\nv inf 0 0\nv 0 1 0\nf 1 2 3\n",           # not a number
                                  b"v 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"])              # two coordinates
def test_any_other_obj_is_left_to_trimesh(text):
    from bsi_icp.mesh import io

    assert io._read_plain_obj(text) is None


def test_the_shared_objs_read_the_same_by_both_readers():
    from bsi_icp.mesh import io

    paths = sorted((DATA / "human").glob("*.obj"))
    if not paths:
        pytest.skip("../shared/data is absent")
    for p in paths:
        data = p.read_bytes()
        fast, ref = io._read_plain_obj(data), io._read_trimesh(p, "obj", data)
        assert fast is not None, p
        for a, b in zip(fast, ref):
            np.testing.assert_array_equal(a, b)
