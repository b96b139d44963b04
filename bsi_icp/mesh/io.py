"""Load, validate, repair and save surfaces (and tet meshes).

Surfaces: PLY (ASCII or binary, any extra vertex or face properties), OFF (also with colours),
STL (ASCII or binary), VTK, VTU read with meshio; OBJ (colours ``v x y z r g b``, relative
indices, ``f v/vt/vn``, groups, quads and polygons) and the OFF variants meshio refuses read
with trimesh. Polygons are fan triangulated, and ``Surface.repairs`` says so. Point clouds:
PLY without faces, XYZ (``x y z`` per line) or any of the surface formats without faces.
Tet meshes: any meshio volume format (vtu, vtk, msh, mesh, ...).

``Surface.file`` (a :class:`MeshFile`) keeps the mesh as stored: its vertices in file order,
its faces, and what :func:`save_like` needs to write the same file with new coordinates
(meshio's cells and point/cell data, or the file's text with the vertex lines rewritten), so a
deformed surface goes back with the input's vertices, faces, colours and properties.

Validation rejects, with the file named in the message: a missing file, an unknown format,
an unreadable file, an empty mesh, NaN or infinite coordinates, faces that index past the
vertex list. Repairs (pymeshlab, reported in ``Surface.repairs``): duplicate vertices,
duplicate faces, zero-area faces, non-manifold edges, unreferenced vertices. A mesh that needs
none of them is returned exactly as stored in the file (vertex count and order unchanged),
so ground truth by shared connectivity survives loading; after a repair, ``vertex_map[i]``
is the file index of vertex i and ``file.to_surface[j]`` the repaired vertex at file vertex j.

Every write is atomic: a temp file in the destination folder, then ``os.replace``.
"""

from __future__ import annotations

import re
import warnings
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_write as _atomic_write
from ..errors import InputError, MeshError
from ..metrics import triangle_areas
from .rows import row_counts

SURFACE_FORMATS = {".ply": "ply", ".obj": "obj", ".off": "off", ".stl": "stl", ".vtk": "vtk",
                   ".vtu": "vtu", ".xyz": "xyz"}
TET_FORMATS = {".vtu": "vtu", ".vtk": "vtk", ".msh": "gmsh", ".mesh": "medit", ".xdmf": "xdmf",
               ".ele": "tetgen", ".node": "tetgen"}
_VOLUME_CELLS = ("tetra", "hexahedron", "wedge", "pyramid", "tetra10", "hexahedron20")


@dataclass
class MeshFile:
    """A surface as its file stores it.

    ``V (n0, 3)`` the vertices in file order, ``F (m0, 3)`` the faces (polygons fan
    triangulated), ``to_surface (n0,)`` the index in the repaired ``Surface.V`` of each file
    vertex (the vertex at the same position; −1 for a vertex a repair removed). ``mesh`` is
    meshio's mesh as read (cells, point and cell data) and ``binary`` its encoding; ``text``
    the file's text when it is written back by rewriting its vertex lines (OBJ, OFF read by
    trimesh).
    """

    path: Path
    V: np.ndarray
    F: np.ndarray
    to_surface: np.ndarray
    mesh: object | None = None
    binary: bool = False
    text: str | None = None


@dataclass
class Surface:
    """A loaded surface ``V (n, 3) float64``, ``F (m, 3) int64`` (``(0, 3)`` for a point cloud).

    ``repairs`` lists what was repaired or converted (empty when the file was used as is),
    ``vertex_map (n,)`` the file index of each vertex (identity when nothing was repaired) and
    ``file`` the mesh as stored (None for a surface built in memory).
    """

    V: np.ndarray
    F: np.ndarray
    path: Path
    repairs: list[str] = field(default_factory=list)
    is_point_cloud: bool = False
    vertex_map: np.ndarray | None = None
    file: MeshFile | None = None

    @property
    def format(self) -> str:
        return self.path.suffix.lower()


# ------------------------------------------------------------------------------ reading
def _check_path(path, formats: dict, kind: str) -> Path:
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: file not found")
    if path.is_dir():
        raise InputError(f"{path}: is a folder, expected a {kind} file")
    if path.suffix.lower() not in formats:
        raise InputError(f"{path}: unknown {kind} format '{path.suffix}'; use one of "
                         f"{', '.join(sorted(formats))}")
    return path


def _read_meshio(path: Path, fmt: str):
    from meshio._helpers import reader_map  # meshio.read() exits the process on a bad file

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            return reader_map[fmt](str(path))
    except Exception as e:  # meshio raises many types for malformed files
        if fmt == "ply" and _ply_vertex_count(path) == 0:
            # meshio's PLY reader fails on an empty element with a numpy message
            raise MeshError(f"{path}: empty mesh (its header declares 0 vertices)") from None
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"{path}: cannot read as {fmt.upper()}: {msg}") from None


_OBJ_VERTEX = re.compile(rb"^[ \t]*v[ \t]", re.M)
_OBJ_FACE = re.compile(rb"^[ \t]*f[ \t]", re.M)
_OBJ_RELATIVE = re.compile(rb"^[ \t]*f[ \t][^\n]*[ \t]-[0-9]", re.M)


def _absolute_obj_indices(data: bytes) -> bytes:
    """The OBJ text with relative (negative) face indices made absolute: ``-1`` is the last
    vertex (texture coordinate, normal) defined above the face line."""
    counts = {b"v": 0, b"vt": 0, b"vn": 0}
    out = []
    for line in data.split(b"\n"):
        tok = line.split()
        if tok and tok[0] in counts:
            counts[tok[0]] += 1
        elif tok and tok[0] == b"f":
            refs = []
            for t in tok[1:]:
                parts = t.split(b"/")
                for i, (key, p) in enumerate(zip((b"v", b"vt", b"vn"), parts)):
                    if p.startswith(b"-") and p[1:].isdigit():
                        parts[i] = str(counts[key] + 1 + int(p)).encode()
                refs.append(b"/".join(parts))
            line = b"f " + b" ".join(refs)
        out.append(line)
    return b"\n".join(out)


_NUM = rb"[-+]?(?:[0-9]+\.?[0-9]*|\.[0-9]+)(?:[eE][-+]?[0-9]+)?"
_PLAIN_V = re.compile(rb"^[ \t]*v[ \t]+(" + _NUM + rb")[ \t]+(" + _NUM + rb")[ \t]+(" + _NUM + rb")"
                      rb"(?:[ \t]+" + _NUM + rb"){0,3}[ \t]*\r?$", re.M)
_PLAIN_F = re.compile(rb"^[ \t]*f[ \t]+([1-9][0-9]*)(?:/[0-9]*){0,2}[ \t]+([1-9][0-9]*)(?:/[0-9]*){0,2}"
                      rb"[ \t]+([1-9][0-9]*)(?:/[0-9]*){0,2}[ \t]*\r?$", re.M)


def _read_plain_obj(data: bytes):
    """(V, F) in file order of an OBJ whose ``v`` lines hold 3 coordinates (and at most 3 more
    numbers, e.g. a colour) and whose ``f`` lines are triangles of positive indices within the
    vertex list, read by two regular expressions; None for any other OBJ (trimesh reads it).
    The most common OBJ, and it spares importing trimesh (0.4 s)."""
    nv, nf = len(_OBJ_VERTEX.findall(data)), len(_OBJ_FACE.findall(data))
    v, f = _PLAIN_V.findall(data), _PLAIN_F.findall(data)
    if not f or len(v) != nv or len(f) != nf:
        return None
    V = np.array(v, dtype=np.float64)   # decimal text to the nearest double, as float() does
    F = np.array(f, dtype=np.int64) - 1
    if F.max() >= len(V):
        return None   # trimesh's path names the face
    return V, F


class _PastIndex(Exception):
    """trimesh met a face index past the vertex list (meshio's reader then names the face)."""


def _read_trimesh(path: Path, fmt: str, data: bytes):
    """(V, F) read by trimesh in file order; None when it finds no faces."""
    import io

    import trimesh

    if fmt == "obj" and _OBJ_RELATIVE.search(data):
        data = _absolute_obj_indices(data)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            m = trimesh.load(io.BytesIO(data), file_type=fmt, process=False, maintain_order=True,
                             force="mesh", skip_materials=True)
    except IndexError:
        raise _PastIndex from None
    except Exception as e:  # trimesh raises many types for malformed files
        msg = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise InputError(f"{path}: cannot read as {fmt.upper()}: {msg}") from None
    V = np.asarray(m.vertices, dtype=np.float64)
    F = np.asarray(m.faces, dtype=np.int64).reshape(-1, 3)
    if len(F) == 0:
        return None
    if fmt == "obj" and len(V) != len(_OBJ_VERTEX.findall(data)):
        raise InputError(f"{path}: {len(_OBJ_VERTEX.findall(data))} vertex lines but {len(V)} vertices "
                         f"read; the file's vertex order cannot be kept")
    return V, F


def _ply_vertex_count(path: Path) -> int | None:
    """The vertex count a PLY header declares (``element vertex N``), None without one."""
    try:
        with open(path, "rb") as f:
            for _ in range(200):   # a header is a few lines; stop at its end
                line = f.readline()
                if not line or line.strip() == b"end_header":
                    return None
                parts = line.split()
                if len(parts) == 3 and parts[:2] == [b"element", b"vertex"] and parts[2].isdigit():
                    return int(parts[2])
    except OSError:
        return None
    return None


def _polygons(cells) -> int:
    """How many of meshio's cells are quads or polygons (fan triangulated by :func:`_triangles`)."""
    return sum(len(b.data) for b in cells if b.type == "quad" or b.type.startswith("polygon"))


def _triangles(cells) -> np.ndarray:
    """Triangles from meshio cell blocks; quads and polygons fan triangulated."""
    tris = []
    for block in cells:
        data = np.asarray(block.data)
        if block.type == "triangle":
            tris.append(data)
        elif block.type in ("quad", "polygon") or block.type.startswith("polygon"):
            k = data.shape[1]
            for a in range(1, k - 1):
                tris.append(data[:, [0, a, a + 1]])
    if not tris:
        return np.zeros((0, 3), dtype=np.int64)
    return np.concatenate(tris).astype(np.int64)


def _read_xyz(path: Path) -> np.ndarray:
    try:
        V = np.loadtxt(path, dtype=float, ndmin=2, comments="#")
    except ValueError as e:
        raise InputError(f"{path}: cannot read as XYZ (x y z per line): {e}") from None
    if V.size and V.shape[1] < 3:
        raise InputError(f"{path}: XYZ lines need 3 coordinates, found {V.shape[1]}")
    return V[:, :3] if V.size else np.zeros((0, 3))


def _validate(path: Path, V: np.ndarray, F: np.ndarray) -> None:
    if len(V) == 0:
        raise MeshError(f"{path}: empty mesh (no vertices)")
    bad = ~np.isfinite(V).all(axis=1)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise MeshError(f"{path}: {int(bad.sum())} vertices have NaN or infinite coordinates, "
                        f"first is vertex {i}; fix or remove them")
    if len(F):
        out = (F < 0).any(axis=1) | (F >= len(V)).any(axis=1)
        if out.any():
            j = int(np.flatnonzero(out)[0])
            raise MeshError(f"{path}: face {j} {F[j].tolist()} indexes past the vertex list "
                            f"(0..{len(V) - 1}); {int(out.sum())} such faces")


def _is_binary(path: Path, fmt: str) -> bool:
    """Whether a PLY or STL file is binary (so that it is written back the same way)."""
    with open(path, "rb") as f:
        head = f.read(512)
    if fmt == "ply":
        return b"format ascii" not in head
    if fmt == "stl":
        return not head.lstrip().startswith(b"solid") or b"facet" not in head
    return False


def _read_file(path: Path, fmt: str):
    """(V, F, MeshFile without to_surface, notes) of a surface file in file order."""
    notes = []
    data = path.read_bytes() if fmt in ("obj", "off") else b""
    tri = m = None
    if fmt == "obj" and _OBJ_FACE.search(data):
        tri = _read_plain_obj(data)
        try:
            tri = tri or _read_trimesh(path, fmt, data)    # meshio misreads colours, -k, v/vt/vn
        except _PastIndex:
            try:
                m = _read_meshio(path, fmt)
            except InputError:
                raise MeshError(f"{path}: a face indexes past the vertex list; fix the face lines") from None
    if tri is not None:
        V, F = tri
        n_lines = len(_OBJ_FACE.findall(data))
        if len(F) > n_lines:
            notes.append(f"triangulated {n_lines} face lines (quads or polygons among them) into {len(F)} triangles")
        text = data.decode("utf-8", errors="surrogateescape")
        return V, F, MeshFile(path, V, F, np.arange(len(V)), text=text), notes
    try:
        m = m if m is not None else _read_meshio(path, fmt)
    except InputError:
        if fmt != "off":
            raise
        try:
            tri = _read_trimesh(path, fmt, data)   # OFF with colours, or with polygons meshio refuses
        except _PastIndex:
            raise MeshError(f"{path}: a face indexes past the vertex list; fix the face lines") from None
        if tri is None:
            raise
        V, F = tri
        text = data.decode("utf-8", errors="surrogateescape")
        return V, F, MeshFile(path, V, F, np.arange(len(V)), text=text), notes
    V = np.asarray(m.points, dtype=np.float64)
    if fmt == "obj" and V.ndim == 2 and V.shape[1] == 6:   # a point cloud with colours
        V = V[:, :3]
    F = _triangles(m.cells)
    if len(F) == 0 and any(c.type in _VOLUME_CELLS for c in m.cells):
        raise MeshError(f"{path}: holds volume cells but no triangles; a surface is expected "
                        f"(load a cage with load_tetmesh)")
    npoly = _polygons(m.cells)
    if npoly:
        notes.append(f"triangulated {npoly} quads or polygons into {len(F) - sum(len(b.data) for b in m.cells if b.type == 'triangle')} triangles")
    return V, F, MeshFile(path, V, F, np.arange(len(V)), mesh=m, binary=_is_binary(path, fmt)), notes


def load_surface(path, allow_point_cloud: bool = True, repair: bool = True) -> Surface:
    """Read, validate and (when needed) repair a surface or point cloud.

    Parameters
    ----------
    path : str or Path
        A surface file (``.ply``, ``.obj``, ``.off``, ``.stl``, ``.vtk``, ``.vtu``; polygons are
        fan triangulated) or a point cloud (``.xyz``, or any of those formats without faces).
    allow_point_cloud : bool
        Accept a file without faces; False makes it a :class:`MeshError`.
    repair : bool
        Repair with pymeshlab what needs it (duplicate vertices and faces, zero-area faces,
        non-manifold edges, unreferenced vertices). A mesh that needs none is returned exactly
        as stored, vertex order included.

    Returns
    -------
    Surface
        ``V (n, 3) float64``, ``F (m, 3) int64`` (``(0, 3)`` for a point cloud), the repairs
        made, and ``vertex_map (n,)``, the file index of each vertex.

    Raises
    ------
    InputError, MeshError
        A missing file or unknown format; an unreadable or empty mesh, NaN or infinite
        coordinates, faces indexing past the vertices, volume cells only; the message names
        the file.
    """
    path = _check_path(path, SURFACE_FORMATS, "surface")
    fmt = SURFACE_FORMATS[path.suffix.lower()]
    notes, mf = [], None
    if fmt == "xyz":
        V, F = _read_xyz(path), np.zeros((0, 3), dtype=np.int64)
    else:
        V, F, mf, notes = _read_file(path, fmt)
    if V.size == 0:
        raise MeshError(f"{path}: empty mesh (no vertices)")
    if V.ndim != 2 or V.shape[1] not in (2, 3):
        raise MeshError(f"{path}: vertices have shape {V.shape}, expected (n, 3)")
    if V.size and V.shape[1] == 2:
        V = np.c_[V, np.zeros(len(V))]
    V = np.ascontiguousarray(V.reshape(-1, 3), dtype=np.float64)
    _validate(path, V, F)
    if mf is None:
        mf = MeshFile(path, V, F, np.arange(len(V)))
    mf.V, mf.F = V, F
    if len(F) == 0:
        if not allow_point_cloud:
            raise MeshError(f"{path}: has no faces (a point cloud); a triangle mesh is needed here")
        return Surface(V, F, path, notes, True, np.arange(len(V)), mf)
    surf = Surface(V, F, path, notes, False, np.arange(len(V)), mf)
    if repair:
        surf = repair_surface(surf)
        mf.to_surface = file_to_surface(V, surf.V)
        surf.file = mf
    return surf


def file_to_surface(V_file: np.ndarray, V: np.ndarray) -> np.ndarray:
    """``(n0,)`` index into ``V`` of the vertex at the same position as each file vertex, −1
    where there is none (a vertex a repair removed). Repairs merge exact duplicates and delete
    vertices, never move one, so equal coordinates identify a vertex."""
    from scipy.spatial import cKDTree

    if len(V) == len(V_file) and np.array_equal(V, V_file):
        return np.arange(len(V))
    d, j = cKDTree(V).query(V_file, k=1)
    return np.where(d == 0.0, j, -1).astype(np.int64)


# ------------------------------------------------------------------------------- repair
def mesh_defects(V: np.ndarray, F: np.ndarray) -> dict:
    """Counts of what ``repair_surface`` fixes: duplicate vertices (equal coordinates, both
    referenced), duplicate faces (same vertex set), zero-area faces (repeated index or area
    ≤ 1e-14·diag²), non-manifold edges (in more than two faces), unreferenced vertices."""
    out = {}
    ref = np.zeros(len(V), bool)
    ref[F.ravel()] = True
    out["duplicate_vertices"] = int(ref.sum() - len(row_counts(V[ref])))
    out["duplicate_faces"] = int(len(F) - len(row_counts(np.sort(F, axis=1))))
    out["zero_area_faces"] = int(zero_area_faces(V, F).sum())
    E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
    out["non_manifold_edges"] = int((row_counts(E) > 2).sum())
    out["unreferenced_vertices"] = int((~ref).sum())
    return out


def zero_area_faces(V: np.ndarray, F: np.ndarray) -> np.ndarray:
    """Mask ``(m,)`` of faces with a repeated vertex or area ≤ 1e-14·(bbox diagonal)²."""
    rep = (F[:, 0] == F[:, 1]) | (F[:, 1] == F[:, 2]) | (F[:, 2] == F[:, 0])
    a = triangle_areas(V, F)
    diag = float(np.linalg.norm(np.ptp(V, axis=0))) or 1.0
    return rep | (a <= 1e-14 * diag * diag)


def repair_surface(surf: Surface) -> Surface:
    """Repair the defects ``mesh_defects`` finds (pymeshlab); unchanged when there are none."""
    d = mesh_defects(surf.V, surf.F)
    if not any(d.values()):
        return surf
    import pymeshlab as ml   # only for a mesh to repair: its import takes 0.15 s

    V, F, vmap = surf.V, surf.F, surf.vertex_map if surf.vertex_map is not None else np.arange(len(surf.V))
    repairs = []
    zero = zero_area_faces(V, F)
    if zero.any():  # our own threshold: pymeshlab's null-face filter only removes exact zeros
        F = F[~zero]
        repairs.append(f"removed {int(zero.sum())} zero-area faces")
    ms = ml.MeshSet()
    ms.add_mesh(ml.Mesh(vertex_matrix=V, face_matrix=F.astype(np.int32),
                        v_scalar_array=vmap.astype(np.float64)))

    def counts():
        m = ms.current_mesh()
        return m.vertex_number(), m.face_number()

    steps = [("meshing_remove_duplicate_vertices", "merged {dv} duplicate vertices"),
             ("meshing_remove_duplicate_faces", "removed {df} duplicate faces"),
             ("meshing_remove_null_faces", "removed {df} zero-area faces"),
             ("meshing_repair_non_manifold_edges", "removed {df} faces at {nm} non-manifold edges"),
             ("meshing_remove_unreferenced_vertices", "removed {dv} unreferenced vertices")]
    for name, text in steps:
        nv0, nf0 = counts()
        ms.apply_filter(name)
        nv1, nf1 = counts()
        if (nv0, nf0) != (nv1, nf1):
            repairs.append(text.format(dv=nv0 - nv1, df=nf0 - nf1, nm=d["non_manifold_edges"]))
    m = ms.current_mesh()
    V2 = np.ascontiguousarray(m.vertex_matrix(), dtype=np.float64)
    F2 = np.ascontiguousarray(m.face_matrix(), dtype=np.int64)
    vmap2 = np.rint(m.vertex_scalar_array()).astype(np.int64)
    if len(F2) == 0:
        raise MeshError(f"{surf.path}: no valid faces left after repair ({'; '.join(repairs)})")
    return Surface(V2, F2, surf.path, surf.repairs + repairs, False, vmap2, surf.file)


# ------------------------------------------------------------------------------ writing
def save_surface(path, V: np.ndarray, F: np.ndarray | None = None, point_data: dict | None = None) -> Path:
    """Write ``V (n, 3)``, ``F (m, 3)`` in the format the suffix names (atomic). ``point_data``
    ``name -> (n,)``: per-vertex fields, written by PLY (vertex properties) and VTK/VTU (point
    data); the other formats cannot hold them and leave them out."""
    import meshio

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in SURFACE_FORMATS:
        raise InputError(f"{path}: unknown surface format '{path.suffix}'; use one of "
                         f"{', '.join(sorted(SURFACE_FORMATS))}")
    fmt = SURFACE_FORMATS[ext]
    V = np.asarray(V, dtype=np.float64)
    F = np.zeros((0, 3), np.int64) if F is None else np.asarray(F, dtype=np.int64)
    if fmt == "xyz":
        _atomic_write(path, lambda p: np.savetxt(p, V, fmt="%.17g"))
        return path
    if fmt == "ply":  # PLY stores 32-bit indices
        F = F.astype(np.int32)
    cells = [("triangle", F)] if len(F) else ([("vertex", np.arange(len(V))[:, None])] if fmt in ("vtk", "vtu") else [])
    pd = {k: np.asarray(v) for k, v in (point_data or {}).items()} if fmt in ("ply", "vtk", "vtu") else {}
    for k, v in pd.items():
        if v.shape != (len(V),):
            raise InputError(f"point_data '{k}' has shape {v.shape} for {len(V)} vertices")
    mesh = meshio.Mesh(V, cells, point_data=pd)
    if fmt == "stl" and not len(F):
        raise InputError(f"{path}: STL cannot store a point cloud; use .ply or .xyz")

    def write(p):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            meshio.write(str(p), mesh, file_format=fmt)

    _atomic_write(path, write)
    return path


def _fmt_coords(V: np.ndarray) -> list[str]:
    return [f"{x!r} {y!r} {z!r}" for x, y, z in V.tolist()]


def _rewrite_obj(text: str, V: np.ndarray) -> str:
    """The OBJ text with the coordinates of its ``v`` lines replaced by ``V`` (in order; the
    rest of each line, colours included, kept); ``vn`` lines and face normal references are
    dropped, since the normals of a deformed surface are not the input's."""
    coords = iter(_fmt_coords(V))
    out = []
    for line in text.split("\n"):
        tok = line.split()
        if tok and tok[0] == "v":
            out.append(" ".join(["v", next(coords), *tok[4:]]))
        elif tok and tok[0] == "vn":
            continue
        elif tok and tok[0] == "f":
            refs = []
            for t in tok[1:]:
                parts = t.split("/")
                refs.append(parts[0] if len(parts) < 2 or not parts[1] else f"{parts[0]}/{parts[1]}")
            out.append(" ".join(["f", *refs]))
        else:
            out.append(line)
    return "\n".join(out)


def _rewrite_off(text: str, V: np.ndarray) -> str:
    """The OFF text with the first three numbers of its vertex lines replaced by ``V``."""
    lines = text.split("\n")
    body = [(i, ln.split("#", 1)[0].split()) for i, ln in enumerate(lines)]
    body = [(i, t) for i, t in body if t]
    head = body[0][1]
    rest = head[1:] if len(head) > 1 else body[1][1]
    first = 1 if len(head) > 1 else 2
    n = int(rest[0])
    coords = _fmt_coords(V)
    for (i, tok), c in zip(body[first:first + n], coords):
        lines[i] = " ".join([c, *tok[3:]])
    return "\n".join(lines)


def save_like(path, mf: MeshFile, V: np.ndarray) -> Path:
    """Write the file ``mf`` was read from with its vertices moved to ``V (n0, 3)``: the same
    vertex order, faces (quads and polygons as stored), colours and other per-vertex and
    per-face properties, encoding (binary or ASCII), in the format of ``path``'s suffix when it
    is the file's (else :func:`save_surface` with ``mf.F``). Atomic."""
    import meshio

    path = Path(path)
    V = np.asarray(V, dtype=np.float64)
    if V.shape != mf.V.shape:
        raise ValueError(f"save_like: {V.shape} coordinates for a file of {mf.V.shape[0]} vertices")
    same = path.suffix.lower() == mf.path.suffix.lower()
    if not same or (mf.mesh is None and mf.text is None):
        return save_surface(path, V, mf.F)
    fmt = SURFACE_FORMATS[path.suffix.lower()]
    if mf.text is not None:
        text = _rewrite_obj(mf.text, V) if fmt == "obj" else _rewrite_off(mf.text, V)
        _atomic_write(path, lambda p: p.write_bytes(text.encode("utf-8", errors="surrogateescape")))
        return path
    m = mf.mesh
    cd = {k: v for k, v in m.cell_data.items() if k != "facet_normals"}  # stale once deformed
    out = meshio.Mesh(V if m.points.shape[1] == 3 else V[:, :m.points.shape[1]], m.cells,
                      point_data=m.point_data, cell_data=cd, field_data=m.field_data)
    kw = {"binary": mf.binary} if fmt in ("ply", "stl") else {}

    def write(p):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            meshio.write(str(p), out, file_format=fmt, **kw)

    _atomic_write(path, write)
    return path


# ----------------------------------------------------------------------------- tet meshes
def load_tetmesh(path) -> tuple[np.ndarray, np.ndarray]:
    """Read a tet mesh: ``V (n, 3) float64``, ``T (m, 4) int64`` (the 'tetra' cells)."""
    path = _check_path(path, TET_FORMATS, "tet mesh")
    m = _read_meshio(path, TET_FORMATS[path.suffix.lower()])
    V = np.ascontiguousarray(m.points, dtype=np.float64)
    tets = [np.asarray(c.data) for c in m.cells if c.type == "tetra"]
    if not tets:
        kinds = sorted({c.type for c in m.cells}) or ["none"]
        raise MeshError(f"{path}: holds no tetrahedra (cells: {', '.join(kinds)}); a tet mesh "
                        f"is needed here, not a surface")
    T = np.concatenate(tets).astype(np.int64)
    if V.shape[1] != 3:
        raise MeshError(f"{path}: vertices have shape {V.shape}, expected (n, 3)")
    _validate(path, V, T)
    return V, T


def save_tetmesh(path, V: np.ndarray, T: np.ndarray, cell_data: dict | None = None) -> Path:
    """Write a tet mesh with per-tet arrays ``cell_data[name] (m,)`` or ``(m, c)`` (atomic)."""
    import meshio

    path = Path(path)
    ext = path.suffix.lower()
    if ext not in TET_FORMATS:
        raise InputError(f"{path}: unknown tet mesh format '{path.suffix}'; use .vtu")
    T = np.asarray(T, dtype=np.int64)
    cd = {k: [np.asarray(v)] for k, v in (cell_data or {}).items()}
    for k, v in cd.items():
        if len(v[0]) != len(T):
            raise InputError(f"cell_data '{k}' has {len(v[0])} values for {len(T)} tets")
    mesh = meshio.Mesh(np.asarray(V, dtype=np.float64), [("tetra", T)], cell_data=cd)
    _atomic_write(path, lambda p: meshio.write(str(p), mesh, file_format=TET_FORMATS[ext]))
    return path
