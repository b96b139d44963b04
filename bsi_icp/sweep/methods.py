"""The methods a sweep can run, each with a pydantic model of its parameters.

A method kind maps to
    params   a pydantic model (every field optional; ``None`` means the method's default),
    run      ``"module:function"`` called in the worker process as
             ``run(source, target, params: dict, ground_truth, landmarks, seed) -> MethodOutput``,
    requires modules that must be importable (optional dependencies are checked before any run),
    element  what distortion and flips are counted on: ``"tet"`` (cage methods) or ``"triangle"``.

Kinds: ``bsi`` and ``baseline`` (bsi_icp.registration.api; parameters are the fields of
bsi_icp.registration.config.RegistrationConfig), the peers ``nricp_amberg``,
``nricp_sumner`` (trimesh) and ``cpd`` (pycpd deformable), and ``snap``, a trivial
closest-vertex method that needs nothing but numpy (a floor for comparisons, and the
stand-in the pipeline tests use). ``python:package.module:function`` runs a user function
with the same signature, with free-form scalar parameters.
"""

from __future__ import annotations

import importlib
import importlib.util
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Callable, Literal, Optional, Union

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, StrictBool, StrictFloat, StrictInt

from bsi_icp.config_io import StrictModel

Pos = Annotated[StrictFloat, Field(gt=0)]
NonNeg = Annotated[StrictFloat, Field(ge=0)]
PosInt = Annotated[StrictInt, Field(gt=0)]


class _Params(StrictModel):
    """Parameters of a method kind (unknown ones are errors)."""


Step = tuple[StrictFloat, StrictFloat, StrictFloat, StrictInt]


class _NricpParams(_Params):
    """The options trimesh's two non-rigid ICPs share (None: trimesh's default)."""
    distance_threshold: Optional[Pos] = None
    use_faces: Optional[StrictBool] = None
    use_vertex_normals: Optional[StrictBool] = None
    neighbors_count: Optional[PosInt] = None


class NricpAmbergParams(_NricpParams):
    """trimesh.registration.nricp_amberg; ``steps`` rows are (ws, wl, wn, max_iter)."""
    steps: Optional[list[Step]] = None
    eps: Optional[Pos] = None
    gamma: Optional[Pos] = None


class NricpSumnerParams(_NricpParams):
    """trimesh.registration.nricp_sumner; ``steps`` rows are (wc, wi, ws, wl, wn) per trimesh."""
    steps: Optional[list[list[StrictFloat]]] = None
    face_pairs_type: Optional[Literal["vertex", "edge"]] = None


class CpdParams(_Params):
    """pycpd.DeformableRegistration on ``n_points`` subsampled source vertices (default 2000);
    the displacement field is then evaluated at every source vertex."""
    alpha: Optional[Pos] = None
    beta: Optional[Pos] = None
    max_iterations: Optional[PosInt] = None
    tolerance: Optional[Pos] = None
    w: Optional[Annotated[StrictFloat, Field(ge=0, lt=1)]] = None
    n_points: Optional[PosInt] = None


class SnapParams(_Params):
    """Move each source vertex the fraction ``alpha`` toward its nearest target vertex;
    ``sleep`` seconds of idle time first (to exercise time limits and restarts)."""
    alpha: Optional[Annotated[StrictFloat, Field(gt=0, le=1)]] = None
    sleep: Optional[NonNeg] = None


class PluginParams(BaseModel):
    model_config = ConfigDict(extra="allow")


@dataclass(frozen=True)
class MethodKind:
    name: str
    params_ref: Union[type[BaseModel], str]   # a model, or "module:Model" imported on first use
    run: str
    requires: tuple[str, ...]
    element: str
    doc: str = ""

    @property
    def params(self) -> type[BaseModel]:
        """The parameter model; bsi and baseline use the registration's own RegistrationConfig,
        so the sweep accepts exactly what ``register`` accepts."""
        return resolve(self.params_ref) if isinstance(self.params_ref, str) else self.params_ref

    def field_names(self) -> list[str]:
        return [f for f in self.params.model_fields if f not in RESERVED]


# set by the sweep itself: the kind chooses the method, the dataset gives landmarks, the sweep the seed
RESERVED = ("method", "landmarks", "seed")
REGISTRATION = "bsi_icp.registration.config:RegistrationConfig"


KINDS: dict[str, MethodKind] = {k.name: k for k in [
    MethodKind("bsi", REGISTRATION, "bsi_icp.sweep.methods:run_bsi", ("bsi_icp.registration.api",), "tet",
               "bsi-ICP (paper 6.2): k-bsi cage deformation, k growing per iteration"),
    MethodKind("baseline", REGISTRATION, "bsi_icp.sweep.methods:run_baseline", ("bsi_icp.registration.api",),
               "tet", "ARAP non-rigid ICP with decaying rigidity weight"),
    MethodKind("nricp_amberg", NricpAmbergParams, "bsi_icp.sweep.peers:run_nricp_amberg", ("trimesh",),
               "triangle", "trimesh optimal-step non-rigid ICP (Amberg et al. 2007)"),
    MethodKind("nricp_sumner", NricpSumnerParams, "bsi_icp.sweep.peers:run_nricp_sumner", ("trimesh",),
               "triangle", "trimesh deformation-transfer non-rigid ICP (Sumner and Popovic 2004)"),
    MethodKind("cpd", CpdParams, "bsi_icp.sweep.peers:run_cpd", ("pycpd",), "triangle",
               "pycpd coherent point drift, deformable (Myronenko and Song 2010)"),
    MethodKind("snap", SnapParams, "bsi_icp.sweep.methods:run_snap", (), "triangle",
               "closest-vertex snapping: a floor for fit, a ceiling for distortion"),
]}


def kind_of(name: str) -> MethodKind:
    """The MethodKind for ``name`` (a registered kind or ``python:module:function``); KeyError if unknown."""
    if name.startswith("python:"):
        target = name[len("python:"):]
        if target.count(":") != 1:
            raise KeyError(name)
        return MethodKind(name, PluginParams, target, (target.split(":")[0],), "triangle", "user function")
    return KINDS[name]


def missing_requirements(kind: MethodKind) -> list[str]:
    """Modules ``kind`` needs that cannot be found (without importing them)."""
    out = []
    for mod in kind.requires:
        try:
            if importlib.util.find_spec(mod) is None:
                out.append(mod)
        except (ImportError, ValueError):
            out.append(mod)
    return out


def resolve(run: str) -> Callable:
    mod, fn = run.split(":")
    return getattr(importlib.import_module(mod), fn)


@dataclass
class MethodOutput:
    """What a method returns to the worker.

    metrics      flat dict of floats/ints (the names of docs/metrics.md)
    timings      stage -> seconds (``total`` at least)
    element      ``"tet"`` or ``"triangle"``: what ``per_element`` and ``flipped`` count
    per_element  name -> ``(m,)`` arrays (isometric, conformal, flipped, sigma_min, ...)
    save         writes the method's outputs into a folder; returns the deformed mesh's file name
    history      per-iteration dicts, if any
    """
    metrics: dict
    timings: dict
    element: str
    per_element: dict
    save: Callable[[Path], Optional[str]]
    history: list = field(default_factory=list)


ALIGNMENT_FILE = "alignment.txt"  # 4x4 [sR | t] of the initial alignment, registration runs


def _registration(method: str, source, target, params, ground_truth, landmarks, seed) -> MethodOutput:
    from bsi_icp.registration.api import register

    cfg = {"method": method, **params}
    if landmarks:
        cfg["landmarks"] = str(landmarks)
    res = register(str(source), str(target), cfg, ground_truth=ground_truth, seed=seed, progress=False)
    suffix = Path(source).suffix.lower()

    metrics = dict(res.metrics)

    def save(out: Path) -> Optional[str]:
        from bsi_icp.registration.guarantee import certify_saved, surface_measures

        res.save(out)
        # the stored certificate is the one recomputed from the files just written
        metrics.update(surface_measures(certify_saved(res, out)))
        # the deformed source lives in the target's frame: reports need the similarity
        # x -> sRx + t that took the source there, to measure distortion against the aligned rest
        np.savetxt(Path(out) / ALIGNMENT_FILE, np.asarray(res.alignment, dtype=float))
        meshes = sorted((not p.stem.endswith("_deformed"), p.name) for p in Path(out).iterdir()
                        if p.suffix.lower() == suffix and not p.name.startswith("cage_"))
        return meshes[0][1] if meshes else None

    per = {k: np.asarray(v) for k, v in (getattr(res, "per_tet", None) or {}).items()}
    return MethodOutput(metrics, dict(res.timings), "tet", per, save, list(getattr(res, "history", [])))


def run_bsi(source, target, params, ground_truth=None, landmarks=None, seed=0) -> MethodOutput:
    return _registration("bsi", source, target, params, ground_truth, landmarks, seed)


def run_baseline(source, target, params, ground_truth=None, landmarks=None, seed=0) -> MethodOutput:
    return _registration("baseline", source, target, params, ground_truth, landmarks, seed)


def surface_output(source, S, F, D, T, G, ground_truth, timings: dict, history=()) -> MethodOutput:
    """MethodOutput of a surface method that deformed ``S`` into ``D`` (scored on triangles);
    the deformed mesh is saved as ``deformed<suffix of source>``."""
    from bsi_icp.sweep.surface import surface_scores, write_surface

    t0 = time.perf_counter()
    metrics, per = surface_scores(S, F, D, T, G, ground_truth=bool(ground_truth))
    timings = dict(timings)
    timings["metrics"] = time.perf_counter() - t0
    timings["total"] = sum(v for k, v in timings.items() if k != "total")
    name = "deformed" + Path(source).suffix.lower()

    def save(out: Path) -> str:
        write_surface(Path(out) / name, D, F)
        return name

    return MethodOutput(metrics, timings, "triangle", per, save, list(history))


def run_snap(source, target, params, ground_truth=None, landmarks=None, seed=0) -> MethodOutput:
    from scipy.spatial import cKDTree

    from bsi_icp.sweep.surface import read_surface

    if params.get("sleep"):
        time.sleep(params["sleep"])
    t0 = time.perf_counter()
    S, F = read_surface(source)
    T, G = read_surface(target)
    alpha = params.get("alpha") or 0.5
    D = S + alpha * (T[cKDTree(T).query(S)[1]] - S)
    return surface_output(source, S, F, D, T, G, ground_truth, {"solve": time.perf_counter() - t0})
