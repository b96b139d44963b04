"""RegistrationResult: the deformed surface, the cage map, metrics, history; ``save()`` writes
the files of docs/registration.md "Outputs", each atomically."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import atomic_path, output_dir, write_json, write_yaml


@dataclass
class RegistrationResult:
    """One registration, like open3d's RegistrationResult: one call, one object.

    Arrays: ``source_V (n_S, 3)``, ``source_F`` the source as its file stores it (file order,
    polygons triangulated), ``deformed_V (n_S, 3)`` its vertices moved (in the target's frame),
    ``cage_V (n_c, 3)`` rest cage (around the aligned source), ``cage_U`` deformed cage,
    ``cage_T (m, 4)``, ``alignment (4, 4)`` the similarity applied before the non-rigid stage.
    """

    method: str
    source_V: np.ndarray
    source_F: np.ndarray
    target_V: np.ndarray
    target_F: np.ndarray
    deformed_V: np.ndarray
    cage_V: np.ndarray
    cage_U: np.ndarray
    cage_T: np.ndarray
    alignment: np.ndarray
    scale: float
    metrics: dict
    history: list
    timings: dict
    config: dict
    per_tet: dict = field(default_factory=dict)
    per_vertex: dict = field(default_factory=dict)   # registration.vertex_maps: name -> (n_S,)
    correspondences: dict = field(default_factory=dict)
    source_path: Path | None = None
    target_path: Path | None = None
    source_file: object | None = None     # mesh.io.MeshFile: the deformed source is written like it
    repairs: dict = field(default_factory=dict)   # "source"/"target": what was repaired for the computation

    def summary(self) -> str:
        """One line: fit, distortion, flipped tets, surface folds, coverage, ground-truth error when
        known, total time."""
        m = self.metrics
        s = (f"{self.method}: fit RMS {m['fit_rms']:.4g} of diagonal, scaled isometric max {m['scaled_isometric_max']:.4g} "
             f"(mean {m['scaled_isometric_mean']:.4g}), flipped tets {m['flipped']}, surface folds {m['surface_folds']}, coverage {m['coverage']:.4g}")
        if "gt_mean" in m:
            s += f", ground-truth error mean {m['gt_mean']:.4g} (initial {m['gt_initial_mean']:.4g})"
        return s + f", {self.timings['total']:.1f}s"

    @property
    def deformed_filename(self) -> str:
        """``<source stem>_deformed<source suffix>`` (PLY for a point cloud, and for a volume format
        that was not read as the source file)."""
        suffix = self.source_path.suffix.lower() if self.source_path is not None else ".ply"
        if suffix == ".xyz" or (suffix in (".vtu", ".vtk") and self.source_file is None):
            suffix = ".ply"
        stem = self.source_path.stem if self.source_path is not None else "source"
        return f"{stem}_deformed{suffix}"

    def save(self, out: str | Path) -> Path:
        """Write deformed source (the input file with its vertices moved; with ``per_vertex`` also ``*_deformed_maps.ply``
        and ``.vtu``, the maps as vertex properties / point data), cage_rest.vtu,
        cage_deformed.vtu, cage_source.vtu, correspondences.npz, metrics.json, history.json,
        config.yaml and registration.json (the alignment and the paths; docs/outputs.md)."""
        from ..mesh.io import save_like, save_surface, save_tetmesh

        out = output_dir(out)
        stem = self.source_path.stem if self.source_path is not None else "source"
        deformed_name = self.deformed_filename
        if self.source_file is not None and self.source_file.V.shape == self.deformed_V.shape:
            save_like(out / deformed_name, self.source_file, self.deformed_V)
        else:
            save_surface(out / deformed_name, self.deformed_V, self.source_F)
        maps = None
        if self.per_vertex:  # the deformed source with its per-vertex maps (ParaView, MeshLab)
            maps = f"{stem}_deformed_maps"
            pv = {k: np.asarray(v) for k, v in self.per_vertex.items()}
            # MeshLab colours by the PLY property "quality": the distance to the target
            save_surface(out / f"{maps}.ply", self.deformed_V, self.source_F, {**pv, "quality": pv["distance"]})
            save_surface(out / f"{maps}.vtu", self.deformed_V, self.source_F, pv)
        save_tetmesh(out / "cage_rest.vtu", self.cage_V, self.cage_T)
        # the cage in the source's own frame: ``cage_file`` of a later run reuses it exactly
        Minv = np.linalg.inv(np.asarray(self.alignment, dtype=float))
        save_tetmesh(out / "cage_source.vtu", self.cage_V @ Minv[:3, :3].T + Minv[:3, 3], self.cage_T)
        cell = {}
        for key, v in self.per_tet.items():
            v = np.asarray(v, dtype=float)
            cell[key] = np.where(np.isfinite(v), v, -1.0)  # VTK has no inf; -1 marks a flipped tet
        save_tetmesh(out / "cage_deformed.vtu", self.cage_U, self.cage_T, cell)
        with atomic_path(out / "correspondences.npz") as tmp:
            with open(tmp, "wb") as fh:
                np.savez_compressed(fh, **{k: np.asarray(v) for k, v in self.correspondences.items()})
        write_json(out / "metrics.json", {**self.metrics, "repairs": self.repairs, "timings": self.timings})
        write_json(out / "history.json", self.history)
        write_yaml(out / "config.yaml", self.config)
        from .manifest import manifest

        # last: its presence marks a complete registration folder (``bsi_icp.load``)
        write_json(out / "registration.json", manifest(self, deformed_name, maps))
        return out

    @property
    def cage_map(self):
        """The map source frame → target frame (alignment, then the cage map), a
        :class:`~bsi_icp.registration.transfer.CageMap`; its ``forward``/``backward`` also
        flag the points outside the cage."""
        from .transfer import CageMap

        return CageMap(self.cage_V, self.cage_U, self.cage_T, self.alignment)

    def transform(self, P, outside: str = "error") -> np.ndarray:
        """Map source-frame points through the registration, Φ(p) = φ(A p).

        A is the alignment (4×4 similarity) and φ the cage map, affine on each rest tet j:
        φ(x) = Σ_k λ_k u_k with λ the barycentrics of x in tet j and u_k its deformed vertices
        (docs/outputs.md, "Frames").

        Parameters
        ----------
        P : array_like, shape (n, 3)
            Points in the source file's frame.
        outside : {"error", "extrapolate", "mls"}
            Points in no rest tet: an InputError with their count; the affine map of the
            nearest tet; or the moving-least-squares extension ``register`` gives the source
            vertices outside the cage.

        Returns
        -------
        ndarray, shape (n, 3)
            Φ(P), in the target's frame.
        """
        return self.cage_map.forward(P, outside).points

    def inverse(self, Q, outside: str = "error") -> np.ndarray:
        """Map target-frame points back to the source frame: Φ⁻¹(q) = A⁻¹ φ⁻¹(q), exactly.

        Every tet of a bsi map has det A_j > 0, so q in deformed tet j has unique barycentrics
        λ there and φ⁻¹(q) = Σ_k λ_k x_k over the rest vertices; where the deformed cage overlaps
        itself the tet q is deepest in is used.

        Parameters
        ----------
        Q : array_like, shape (n, 3)
            Points in the target's frame.
        outside : {"error", "extrapolate"}
            Points in no deformed tet: an InputError with their count, or the inverse affine
            map of the nearest tet (``mls`` has no exact inverse).

        Returns
        -------
        ndarray, shape (n, 3)
            Φ⁻¹(Q), in the source file's frame.
        """
        return self.cage_map.backward(Q, outside).points
