"""``bsi-icp apply OUT INPUT -o FILE``: a saved registration applied to other data.

INPUT by its suffix: a mesh or a point cloud (PLY, OBJ, OFF, STL, VTK, VTU, XYZ; the output
has the input's connectivity, in the format of FILE's suffix), a CSV of points (``.csv``), or a
landmark file (``.txt``, see mesh.pointfiles). Points are mapped source → target (``--inverse``:
target → source). Points outside the cage follow ``--outside`` (registration.transfer); the
extrapolated ones are flagged: an ``outside`` field in PLY/VTK/VTU and CSV outputs, else a
file ``<FILE stem>_outside.txt`` of their indices.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import typer

POINT_DATA_FORMATS = (".ply", ".vtk", ".vtu")


def apply_cmd(
    out: Path = typer.Argument(..., help="registration folder (the -o of 'bsi-icp register')"),
    input: Path = typer.Argument(..., help="mesh or point cloud (PLY, OBJ, OFF, STL, VTK, VTU, XYZ), "
                                            "CSV of points, or landmark file (.txt)"),
    output: Path = typer.Option(..., "-o", "--output", help="output file (mesh format, .csv, or .csv for landmarks)"),
    inverse: bool = typer.Option(False, "--inverse", help="map target → source (exact, tet by tet)"),
    outside: str = typer.Option("error", "--outside",
                                help="points outside the cage: error | extrapolate (nearest tet's affine map) "
                                     "| mls (forward: as register maps source vertices outside the cage)"),
):
    """Map a mesh, point cloud, CSV of points or landmark file through a saved registration."""
    from ..atomic import output_file
    from ..errors import InputError
    from ..registration.saved import load
    from ..registration.transfer import OUTSIDE_POLICIES

    if outside not in OUTSIDE_POLICIES:
        raise InputError(f"--outside: expected one of {', '.join(OUTSIDE_POLICIES)}, got {outside!r}")
    if not input.exists():
        raise InputError(f"{input}: file not found")
    output_file(output)
    res = load(out)
    kind = input.suffix.lower()
    if kind == ".txt":
        n, flagged = _landmarks(res, input, output, inverse, outside)
    elif kind == ".csv":
        n, flagged = _csv(res, input, output, inverse, outside)
    else:
        n, flagged = _surface(res, input, output, inverse, outside)
    where = "target → source" if inverse else "source → target"
    msg = f"mapped {n} points ({where})"
    if flagged:
        msg += f", {flagged[0]} outside the cage extrapolated ({outside}; flagged in {flagged[1]})"
    typer.echo(f"{msg} -> {output}")


def _map(res, P, inverse, outside):
    m = res.cage_map
    return m.backward(P, outside) if inverse else m.forward(P, outside)


def _flag_note(got, where) -> tuple[int, str] | None:
    n = int(got.outside.sum())
    return (n, where) if n else None


def _surface(res, input, output, inverse, outside):
    from ..errors import InputError
    from ..mesh.io import SURFACE_FORMATS, load_surface, save_surface

    if output.suffix.lower() not in SURFACE_FORMATS:
        raise InputError(f"{output}: a mesh or point cloud is written as one of {', '.join(sorted(SURFACE_FORMATS))}")
    S = load_surface(input, allow_point_cloud=True, repair=False)  # the file's own vertices and faces
    got = _map(res, S.V, inverse, outside)
    flags = got.outside.astype(np.uint8)
    F = S.F if len(S.F) else None
    if output.suffix.lower() in POINT_DATA_FORMATS:
        save_surface(output, got.points, F, {"outside": flags} if outside != "error" else None)
        return len(S.V), _flag_note(got, f"the 'outside' field of {output.name}")
    save_surface(output, got.points, F)
    if outside != "error":
        side = output.with_name(f"{output.stem}_outside.txt")
        _write_indices(side, np.flatnonzero(got.outside))
        return len(S.V), _flag_note(got, side.name)
    return len(S.V), None


def _write_indices(path: Path, idx: np.ndarray) -> None:
    from ..atomic import atomic_path

    with atomic_path(path) as tmp:
        tmp.write_text("# 0-based indices of the points outside the cage (extrapolated)\n"
                       + "".join(f"{int(i)}\n" for i in idx))


def _csv(res, input, output, inverse, outside):
    from ..mesh.pointfiles import read_points_csv, write_points_csv

    table = read_points_csv(input)
    got = _map(res, table.points, inverse, outside)
    write_points_csv(output, got.points, table, {"outside": got.outside})
    return len(got.points), _flag_note(got, f"the 'outside' column of {output.name}")


def _vertices(path, role: str):
    """The vertices of the registration's ``role`` surface as its file stores them."""
    def read():
        from ..errors import InputError
        from ..mesh.io import load_surface

        if path is None or not Path(path).is_file():
            raise InputError(f"the {role} this registration recorded ({path}) is not found; the landmark "
                             f"output needs it (its vertices)")
        return load_surface(path, allow_point_cloud=True, repair=False).V

    return read


def _landmarks(res, input, output, inverse, outside):
    """Landmarks mapped; for each the nearest vertex of the other side's surface and its
    distance, and the distance to the reference the file pairs it with."""
    from scipy.spatial import cKDTree

    from ..mesh.pointfiles import read_landmark_points, write_points_csv

    src, tgt = _vertices(res.source_path, "source"), _vertices(res.target_path, "target")
    lm = read_landmark_points(input, inverse, surface=tgt if inverse else src, other=src if inverse else tgt)
    got = _map(res, lm.points, inverse, outside)
    V = (src if inverse else tgt)()
    d, nearest = cKDTree(V).query(got.points)
    ref = np.linalg.norm(got.points - lm.reference, axis=1)
    side = "source" if inverse else "target"
    extra = {"line": lm.line, "input_vertex": lm.vertex, f"nearest_{side}_vertex": nearest,
             "nearest_distance": d, f"reference_{side}_vertex": lm.reference_vertex,
             "reference_distance": np.where(np.isfinite(ref), ref, np.nan), "outside": got.outside}
    write_points_csv(output, got.points, None, extra)
    return len(got.points), _flag_note(got, f"the 'outside' column of {output.name}")


def attach(app: typer.Typer) -> None:
    app.command("apply")(apply_cmd)
