"""Every common variant of the surface formats loads in file order, and ``save_like`` writes the
same file back with moved vertices: the same vertex lines, faces, colours and properties."""

import struct

import meshio
import numpy as np
import pytest

from bsi_icp.mesh.io import load_surface, save_like

# a tetrahedron: 4 vertices, 4 faces (file indices 0-based here)
TV = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [0, 0, 1]], float)
TF = np.array([[0, 2, 1], [0, 1, 3], [0, 3, 2], [1, 2, 3]])


def obj_lines(path, lines):
    path.write_text("\n".join(lines) + "\n")
    return path


def _canonical(F):
    F = np.asarray(F)
    r = np.argmin(F, axis=1)
    G = np.stack([F[np.arange(len(F)), (r + k) % 3] for k in range(3)], axis=1)
    return G[np.lexsort(G.T[::-1])]


def obj_colour(d):
    return obj_lines(d / "colour.obj", [f"v {x:g} {y:g} {z:g} {i / 4:g} 0.5 {1 - i / 4:g}" for i, (x, y, z) in enumerate(TV)]
                     + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in TF])


def obj_relative(d):
    # faces interleaved with vertices: -1 is the last vertex above the face line
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in TV[:3]] + ["f -3 -1 -2"]
    lines += [f"v {x:g} {y:g} {z:g}" for x, y, z in TV[3:]]
    lines += [f"f {a - 4} {b - 4} {c - 4}" for a, b, c in TF[1:]]
    return obj_lines(d / "relative.obj", lines)


def obj_vt_vn(d):
    lines = [f"v {x:g} {y:g} {z:g}" for x, y, z in TV]
    lines += [f"vt {u:g} {v:g}" for u, v in np.random.default_rng(0).random((7, 2))]
    lines += ["vn 0 0 1", "vn 0 1 0"]
    vt = [[5, 1, 7], [2, 6, 3], [4, 4, 1], [7, 2, 5]]
    lines += ["f " + " ".join(f"{a + 1}/{t}/{1 + (a % 2)}" for a, t in zip(f, ts)) for f, ts in zip(TF, vt)]
    return obj_lines(d / "vtvn.obj", lines)


def obj_quads(d):
    # a cube of quads and a pyramid's pentagon: polygons are fan triangulated
    V = np.array([[0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0], [0, 0, 1], [1, 0, 1], [1, 1, 1], [0, 1, 1]], float)
    Q = [[1, 4, 3, 2], [5, 6, 7, 8], [1, 2, 6, 5], [2, 3, 7, 6], [3, 4, 8, 7], [4, 1, 5, 8]]
    return obj_lines(d / "quads.obj", [f"v {x:g} {y:g} {z:g}" for x, y, z in V] + ["f " + " ".join(map(str, q)) for q in Q])


def obj_groups(d):
    lines = ["o first"] + [f"v {x:g} {y:g} {z:g}" for x, y, z in TV[:3]] + ["usemtl a", "f 1 3 2"]
    lines += ["g second"] + [f"v {x:g} {y:g} {z:g}" for x, y, z in TV[3:]] + [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in TF[1:]]
    return obj_lines(d / "groups.obj", lines)


def ply_extra(binary):
    def make(d):
        pd = {"red": np.array([255, 0, 10, 20], np.uint8), "quality": np.arange(4.0), "label": np.arange(4, dtype=np.int32)}
        m = meshio.Mesh(TV, [("triangle", TF)], point_data=pd)
        p = d / f"extra_{'bin' if binary else 'ascii'}.ply"
        meshio.write(p, m, binary=binary)
        return p
    return make


def off_colour(d):
    p = d / "colour.off"
    p.write_text("COFF\n# a comment\n4 4 0\n" + "".join(f"{x:g} {y:g} {z:g} {40 * i} 100 200 255\n" for i, (x, y, z) in enumerate(TV))
                 + "".join(f"3 {a} {b} {c}\n" for a, b, c in TF))
    return p


def off_face_colour(d):
    p = d / "facecolour.off"
    p.write_text("OFF\n4 4 0\n" + "".join(f"{x:g} {y:g} {z:g}\n" for x, y, z in TV)
                 + "".join(f"3 {a} {b} {c} 255 0 0\n" for a, b, c in TF))
    return p


def stl_ascii(d):
    p = d / "ascii.stl"
    body = "".join("facet normal 0 0 0\n outer loop\n" + "".join(f"  vertex {x:g} {y:g} {z:g}\n" for x, y, z in TV[f])
                   + " endloop\nendfacet\n" for f in TF)
    p.write_text("solid t\n" + body + "endsolid t\n")
    return p


def stl_binary(d):
    p = d / "binary.stl"
    data = b"\0" * 80 + struct.pack("<I", len(TF))
    for f in TF:
        data += struct.pack("<12fH", 0, 0, 0, *TV[f].ravel(), 0)
    p.write_bytes(data)
    return p


VARIANTS = {"obj colour": obj_colour, "obj relative": obj_relative, "obj v/vt/vn": obj_vt_vn,
            "obj quads": obj_quads, "obj groups": obj_groups, "ply binary extras": ply_extra(True),
            "ply ascii extras": ply_extra(False), "off colour": off_colour, "off face colour": off_face_colour,
            "stl ascii": stl_ascii, "stl binary": stl_binary}


@pytest.mark.parametrize("name", list(VARIANTS))
def test_variant_loads_in_file_order(name, tmp_path):
    p = VARIANTS[name](tmp_path)
    s = load_surface(p)
    if name == "obj quads":
        assert s.V.shape == (8, 3) and s.F.shape == (12, 3)
        assert any("triangulated 6 face lines" in r for r in s.repairs)
        return
    assert s.repairs == []
    if name.startswith("stl"):   # a triangle soup: meshio merges the corners
        assert np.allclose(np.sort(s.V[s.F].reshape(-1, 9), 0), np.sort(TV[TF].reshape(-1, 9), 0), atol=1e-6)
        return
    np.testing.assert_allclose(s.V, TV)
    np.testing.assert_array_equal(_canonical(s.F), _canonical(TF))


@pytest.mark.parametrize("name", list(VARIANTS))
def test_save_like_keeps_faces_and_properties(name, tmp_path):
    p = VARIANTS[name](tmp_path)
    s = load_surface(p)
    moved = s.file.V * 3.0 + 1.0
    out = save_like(tmp_path / f"out{p.suffix}", s.file, moved)
    t = load_surface(out, repair=False)
    np.testing.assert_allclose(t.file.V, moved, atol=1e-5)
    np.testing.assert_array_equal(t.file.F, s.file.F)
    a, b = p.read_bytes(), out.read_bytes()
    if name == "obj colour":   # the colour columns are kept as written
        cols = [ln.split()[4:] for ln in out.read_text().splitlines() if ln.startswith("v ")]
        assert cols == [ln.split()[4:] for ln in p.read_text().splitlines() if ln.startswith("v ")]
    if name == "obj v/vt/vn":   # texture coordinates kept, the input's normals dropped (stale once deformed)
        assert [ln for ln in b.decode().splitlines() if ln.startswith("vt")] == \
               [ln for ln in a.decode().splitlines() if ln.startswith("vt")]
        assert b"vn" not in b and all(f.count("/") == 1 for ln in b.decode().splitlines() if ln.startswith("f ")
                                      for f in ln.split()[1:])
    if name == "obj quads":
        assert [ln for ln in b.decode().splitlines() if ln.startswith("f")] == \
               [ln for ln in a.decode().splitlines() if ln.startswith("f")]
    if name == "off colour":
        rows = [ln.split()[3:] for ln in out.read_text().splitlines()[3:7]]
        assert rows == [[str(40 * i), "100", "200", "255"] for i in range(4)]
    if name.startswith("ply"):
        m = meshio.read(out)
        np.testing.assert_array_equal(m.point_data["red"], [255, 0, 10, 20])
        np.testing.assert_array_equal(m.point_data["label"], np.arange(4))
        assert (b"format ascii" in b) == (b"format ascii" in a)
    if name == "stl binary":
        assert not b.startswith(b"solid") and len(b) == len(a)
    if name == "stl ascii":
        assert b.startswith(b"solid")
