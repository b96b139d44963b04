"""Handle-based volumetric deformation (paper §6.1, Figures 1 and 2): ``bsi-icp deform``.

A config names a tet mesh (a file meshio reads, or a generator such as the paper's 30×5×5
bar), handles (vertex selections moved rigidly or to given positions), an energy, a space with
its bound k and a backend. The map starts at the identity and is optimized by Algorithm 2 (or
by the eqc τ-loop); the output carries the per-tet singular values measured on the result.
"""

from __future__ import annotations

import contextlib
import io
import time
from pathlib import Path
from typing import Annotated, Literal, Optional, Union

import numpy as np
from pydantic import Field, field_validator, model_validator

from . import metrics
from .atomic import output_dir, write_json, write_yaml
from .config_io import StrictModel as _Strict
from .errors import ConfigError, InputError, MeshError
from .mesh import generate
from .sv import problem as pb
from .sv.algorithm import algorithm2, eqc
from .sv.energies import ENERGIES
from .sv.solvers import get_solver
from .sv.spaces import SPACES, Space
from .mesh.io import save_tetmesh
from .mesh.tetmesh import TetMesh

Finite = Annotated[float, Field(allow_inf_nan=False)]
Vec3 = tuple[Finite, Finite, Finite]
Cells = Annotated[int, Field(ge=1)]
MAX_CELLS = 200_000   # generated meshes: at most 1.2 million tets (6 per cell)


class Generator(_Strict):
    """A generated mesh: ``bar`` (unit cells, size = cells per axis) or ``cube`` (unit cube)."""

    generator: Literal["bar", "cube", "box"]
    cells: tuple[Cells, Cells, Cells] = (30, 5, 5)
    size: Optional[Vec3] = None

    @model_validator(mode="after")
    def _size(self):
        n = self.cells[0] ** 3 if self.generator == "cube" else int(np.prod(self.cells))
        if n > MAX_CELLS:
            raise ValueError(f"{n} cells is more than the {MAX_CELLS} a generated mesh may have; use fewer cells")
        if self.size is not None and min(self.size) <= 0:
            raise ValueError(f"size must be positive, got {list(self.size)}")
        return self


class Select(_Strict):
    """Vertices inside an axis-aligned box (any bound may be left out), or explicit indices."""

    x_min: Optional[Finite] = None
    x_max: Optional[Finite] = None
    y_min: Optional[Finite] = None
    y_max: Optional[Finite] = None
    z_min: Optional[Finite] = None
    z_max: Optional[Finite] = None
    vertices: Optional[list[Annotated[int, Field(ge=0)]]] = None
    corners: bool = False  # the 8 corners of the mesh's bounding box


class Rotation(_Strict):
    axis: Vec3
    degrees: Finite


class Handle(_Strict):
    """Selected vertices keep their place (``fixed``), move rigidly (rotate about ``about``, then
    translate) or move to explicit ``targets`` (one per selected vertex, in index order)."""

    select: Select
    fixed: bool = False
    rotate: list[Rotation] = Field(default_factory=list)
    translate: Vec3 = (0.0, 0.0, 0.0)
    about: Union[Literal["centroid"], Vec3] = "centroid"
    targets: Optional[list[Vec3]] = None
    offsets: Optional[list[Vec3]] = None  # per-vertex displacement, one per selected vertex


class DeformConfig(_Strict):
    """Full configuration of one deformation; every field has a documented default."""

    mesh: Union[str, Generator]
    handles: list[Handle]
    hard: bool = True
    handle_weight: float = Field(1e3, gt=0, allow_inf_nan=False)
    energy: str = "arap"
    space: str = "none"
    k: float = 2.0
    solver: str = "active"
    max_rounds: int = Field(30, ge=1)
    eps: float = Field(1e-4, ge=0)
    eqc_k0: float = Field(50.0, ge=1)
    eqc_max_outer: int = Field(30, ge=1)
    eqc_bisect: bool = True
    eqc_rel_tol: float = Field(1e-3, gt=0, lt=1)
    min_scale: float = Field(1e-4, gt=0)
    aaap_weight: float = Field(0.0, ge=0)  # optional smoothness added to other energies

    @field_validator("energy")
    @classmethod
    def _energy(cls, v):
        if v not in ENERGIES:
            raise ValueError(f"unknown energy {v!r}; choose one of {', '.join(ENERGIES)}")
        return v

    @field_validator("space")
    @classmethod
    def _space(cls, v):
        if v not in SPACES or v == "eqc":
            raise ValueError(f"unknown space {v!r}; choose one of none, bi, bsi, bcd")
        return v

    @field_validator("k")
    @classmethod
    def _k(cls, v):
        if not (np.isfinite(v) and v >= 1.0):
            raise ValueError(f"k must be a number >= 1, got {v}")
        return v


# ------------------------------------------------------------------------------- inputs
def load_mesh(spec: Union[str, Generator], base: Path | None = None) -> TetMesh:
    """The tet mesh of a config: a generator or a meshio volume file."""
    if isinstance(spec, Generator):
        if spec.generator == "bar":
            V, T = generate.bar(*spec.cells)
        elif spec.generator == "cube":
            V, T = generate.cube(spec.cells[0])
        else:
            V, T = generate.box(*spec.cells, size=spec.size or (1.0, 1.0, 1.0))
        return TetMesh(V, T)
    path = Path(spec)
    if base is not None and not path.is_absolute() and not path.exists():
        path = base / path
    return TetMesh(*read_tetmesh(path))


def read_tetmesh(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and tets of a meshio-readable volume file; clear errors otherwise."""
    import meshio

    if not path.is_file():
        raise InputError(f"{path}: mesh file not found")
    said = io.StringIO()
    try:  # meshio raises many types; its vtu reader prints to stderr and raises SystemExit
        with contextlib.redirect_stderr(said):
            m = meshio.read(str(path))
    except (Exception, SystemExit) as exc:
        msg = " ".join((str(exc) if not isinstance(exc, SystemExit) else said.getvalue()).split())
        raise InputError(f"{path}: cannot read the mesh ({msg or type(exc).__name__}); "
                         "is it a volume mesh meshio reads?") from None
    tets = [c.data for c in m.cells if c.type == "tetra"]
    if not tets:
        kinds = ", ".join(sorted({c.type for c in m.cells})) or "no cells"
        raise MeshError(f"{path}: a tetrahedral mesh is needed, the file has {kinds} "
                        "(tetrahedralize a surface first, e.g. with pytetwild)")
    try:
        return np.asarray(m.points, dtype=float)[:, :3], np.concatenate(tets).astype(np.int64)
    except Exception as exc:
        raise MeshError(f"{path}: malformed mesh data ({exc})") from None


def rotation_matrix(axis, degrees) -> np.ndarray:
    """Rotation about ``axis`` by ``degrees`` (Rodrigues)."""
    a = np.asarray(axis, dtype=float)
    if np.linalg.norm(a) == 0:
        raise ConfigError("a rotation axis must be non-zero")
    a = a / np.linalg.norm(a)
    th = np.deg2rad(degrees)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + np.sin(th) * K + (1 - np.cos(th)) * K @ K


def select_vertices(V: np.ndarray, sel: Select) -> np.ndarray:
    if sel.vertices is not None:
        idx = np.asarray(sel.vertices, dtype=np.int64)
        if idx.size and (idx.min() < 0 or idx.max() >= len(V)):
            raise ConfigError(f"handle selects vertex indices outside 0..{len(V) - 1}")
        return np.unique(idx)
    if sel.corners:
        lo, hi = V.min(0), V.max(0)
        corners = np.array([[hi[i] if (c >> i) & 1 else lo[i] for i in range(3)] for c in range(8)])
        d = np.linalg.norm(V[:, None, :] - corners[None], axis=2)
        return np.unique(np.argmin(d, axis=0))
    ok = np.ones(len(V), dtype=bool)
    tol = 1e-9 * max(1.0, float(np.abs(V).max()))
    for ax, name in enumerate("xyz"):
        lo, hi = getattr(sel, f"{name}_min"), getattr(sel, f"{name}_max")
        if lo is not None:
            ok &= V[:, ax] >= lo - tol
        if hi is not None:
            ok &= V[:, ax] <= hi + tol
    return np.flatnonzero(ok)


def handle_targets(V: np.ndarray, handles: list[Handle]) -> tuple[np.ndarray, np.ndarray]:
    """Selected vertex indices and their target positions; a vertex in two handles is an error."""
    all_idx, all_tgt = [], []
    for i, h in enumerate(handles):
        idx = select_vertices(V, h.select)
        if len(idx) == 0:
            raise ConfigError(f"handles[{i}] selects no vertex ({h.select.model_dump(exclude_none=True)}); "
                              "widen its box or list vertices")
        P = V[idx]
        if h.targets is not None:
            if len(h.targets) != len(idx):
                raise ConfigError(f"handles[{i}] has {len(h.targets)} targets for {len(idx)} selected vertices")
            tgt = np.asarray(h.targets, dtype=float)
        elif h.fixed:
            tgt = P.copy()
        else:
            c = P.mean(0) if h.about == "centroid" else np.asarray(h.about, dtype=float)
            R = np.eye(3)
            for r in h.rotate:
                R = rotation_matrix(r.axis, r.degrees) @ R
            tgt = (P - c) @ R.T + c + np.asarray(h.translate, dtype=float)
            if h.offsets is not None:
                if len(h.offsets) != len(idx):
                    raise ConfigError(f"handles[{i}] has {len(h.offsets)} offsets for {len(idx)} selected vertices")
                tgt = tgt + np.asarray(h.offsets, dtype=float)
        all_idx.append(idx)
        all_tgt.append(tgt)
    idx = np.concatenate(all_idx)
    if len(np.unique(idx)) != len(idx):
        raise ConfigError("two handles select the same vertex; make the selections disjoint")
    return idx, np.concatenate(all_tgt)


# ---------------------------------------------------------------------------------- run
def deform(cfg: DeformConfig, base: Path | None = None, progress=None, solver=None,
           keep_on_interrupt: bool = False) -> dict:
    """Deform a tet mesh so that its handles reach their targets (paper §6.1).

    With U (n, 3) the deformed vertices and A_j the Jacobian of tet j, Algorithm 2 minimizes

        E(U) (+ Σ_i w ‖u_i − p_i‖² for soft handles)   s.t.   A_j ∈ space(k) for every tet,
        u_i = p_i for hard handles,

    with E the energy of ``cfg.energy`` (arap, aaap, dirichlet, lscm, l1cm) and the space of
    ``cfg.space`` (bi: 1/k ≤ σ ≤ k; bsi: s/k ≤ σ ≤ s·k; bcd: σmax ≤ k σmin), one convex step
    problem per round. ``energy: eqc`` instead runs the τ-loop of eq. (15),
    min τ s.t. σmax ≤ k σmin + τ, lowering k until the measured maximum stops decreasing.

    Parameters
    ----------
    cfg : DeformConfig
        The validated configuration (docs/deformation.md, "Config reference").
    base : Path, optional
        Folder that relative mesh paths are also tried in (the config file's folder).
    progress : callable, optional
        Called with each round's history entry (eqc: each outer iteration's).
    solver : object, optional
        A backend with ``solve(problem, warm=None)``; overrides ``cfg.solver``.
    keep_on_interrupt : bool
        A Ctrl-C after the first accepted round (eqc: the first outer iteration) returns the
        map reached so far, measured like a finished one, with ``metrics['interrupted']``
        True; otherwise the KeyboardInterrupt propagates.

    Returns
    -------
    dict
        ``mesh`` the rest :class:`TetMesh` (n vertices, m tets); ``U (n, 3)`` the deformed
        vertices; ``per_tet`` the per-tet arrays ``(m,)`` of :func:`bsi_icp.metrics.tet_distortion`;
        ``metrics`` the summary (docs/metrics.md; plus ``handle_residual`` max_i |u_i − p_i|,
        ``certificate``, ``conformal_spread`` p95 − p5, rounds, seconds); ``history`` one entry
        per round (eqc: per outer iteration).
    """
    t0 = time.perf_counter()
    mesh = load_mesh(cfg.mesh, base)
    idx, tgt = handle_targets(mesh.V, cfg.handles)
    handles = pb.Handles(idx, tgt, hard=cfg.hard, weight=cfg.handle_weight)
    solver = get_solver(cfg.solver) if solver is None else solver
    weights = {"aaap": cfg.aaap_weight} if cfg.aaap_weight else {}
    history: list = []
    if cfg.energy == "eqc":
        def at_k(k):
            return pb.build(mesh, "eqc", Space("eqc", k, min_scale=cfg.min_scale), handles, weights=weights)

        def conformal(U):
            return float(np.max(metrics.tet_distortion(mesh.jacobians(U))["conformal"]))

        U, outer, last = eqc(at_k, mesh.V, solver, conformal, k0=cfg.eqc_k0, max_outer=cfg.eqc_max_outer,
                             bisect=cfg.eqc_bisect, rel_tol=cfg.eqc_rel_tol, max_rounds=cfg.max_rounds,
                             eps=cfg.eps, callback=progress, keep_on_interrupt=keep_on_interrupt)
        interrupted = last is not None and last.interrupted
        history = [{"eqc": h} for h in outer]
        final_problem, x = (last.problem, last.x) if last is not None else (None, None)
        scale = None
    else:
        space = Space(cfg.space, cfg.k, min_scale=cfg.min_scale)
        tmpl = pb.build(mesh, cfg.energy, space, handles, weights=weights)
        res = algorithm2(tmpl.round, tmpl.initial_x(mesh.V), solver, max_rounds=cfg.max_rounds,
                         eps=cfg.eps, callback=progress, keep_on_interrupt=keep_on_interrupt)
        interrupted = res.interrupted
        history = res.history
        U = tmpl.U(res.x)
        final_problem, x = res.problem, res.x
        scale = float(res.x[tmpl.layout.names["s"]][0]) if "s" in tmpl.layout.names else None
    A = mesh.jacobians(U)
    vol_scale = metrics.volume_scale(mesh.total_volume, float(np.sum(np.linalg.det(A) * mesh.volumes)) * mesh.total_volume)
    per = metrics.tet_distortion(A, scale if scale is not None else vol_scale)
    summary = metrics.summarize(per, mesh.volumes)
    summary["scale"] = scale if scale is not None else vol_scale
    summary["handle_residual"] = float(np.max(np.abs(U[idx] - tgt)))
    if final_problem is not None:
        summary["certificate"] = final_problem.residuals(x)
    summary["conformal_spread"] = float(np.percentile(per["conformal"], 95) - np.percentile(per["conformal"], 5)) \
        if not per["flipped"].any() else float("inf")
    summary["rounds"] = len(history)
    last = history[-1] if history and cfg.energy != "eqc" else {}
    summary["solver_certified"] = bool(last["certified"]) if "certified" in last else None
    summary["interrupted"] = bool(interrupted)
    summary["seconds"] = time.perf_counter() - t0
    if cfg.energy == "eqc":  # rounds = outer τ-iterations; k = the bound of the last accepted one
        summary["eqc_outer"] = len(history)
        summary["inner_rounds"] = int(sum(h["eqc"]["rounds"] for h in history))
        # k: the bound of the run that produced the kept map (the least measured maximum; it
        # may come from a run that ended with τ > 0); eqc_lower: the largest k at which
        # Algorithm 2 found no map with τ ≤ 0
        k_final = min((h["eqc"] for h in history), key=lambda h: h["measured"])["k"]
        summary["eqc_lower"] = history[-1]["eqc"]["lo"]
    else:
        summary["inner_rounds"] = len(history)
        k_final = cfg.k
    summary.update({"energy": cfg.energy, "space": cfg.space if cfg.energy != "eqc" else "eqc",
                    "k": k_final, "solver": cfg.solver, "tets": mesh.m, "vertices": mesh.n})
    return {"mesh": mesh, "U": U, "per_tet": per, "metrics": summary, "history": history}


def write_outputs(out: Path, result: dict, cfg: DeformConfig) -> None:
    """rest.vtu, deformed.vtu (per-tet σ, distortions, flipped), metrics/history/config files."""
    out = output_dir(out)
    mesh = result["mesh"]
    save_tetmesh(out / "rest.vtu", mesh.V, mesh.T)
    per = result["per_tet"]
    cell = {"sigma_min": per["sigma_min"], "sigma_max": per["sigma_max"], "det": per["det"],
            "conformal": np.where(np.isfinite(per["conformal"]), per["conformal"], -1.0),
            "isometric": np.where(np.isfinite(per["isometric"]), per["isometric"], -1.0),
            "scaled_isometric": np.where(np.isfinite(per["scaled_isometric"]), per["scaled_isometric"], -1.0),
            "flipped": per["flipped"].astype(np.int32)}
    save_tetmesh(out / "deformed.vtu", result["U"], mesh.T, cell)
    write_json(out / "metrics.json", result["metrics"])
    write_json(out / "history.json", result["history"])
    write_yaml(out / "config.yaml", cfg.model_dump(mode="json"))


def bound_of(m: dict):
    """The bound a deformation claims, from its metrics: scaled isometric for bsi (its s) and
    bi (s = 1), conformal for bcd, injectivity for eqc (it minimizes the conformal bound, the
    value reached is measured), none for the space without bounds."""
    from .certificate import Bound

    space = m["space"]
    if space == "bsi":
        return Bound("scaled_isometric", k=float(m["k"]), s=float(m["scale"]))
    if space == "bi":
        return Bound("scaled_isometric", k=float(m["k"]), s=1.0)
    if space == "bcd":
        return Bound("conformal", k=float(m["k"]))
    if space == "eqc":
        return Bound("injective")
    return Bound("none")


def certify_written(out: Path, result: dict):
    """The certificate of the written map, recomputed from ``out/rest.vtu`` and
    ``out/deformed.vtu`` for the bound the run claims; its measures are added to
    ``out/metrics.json`` and to ``result['metrics']``."""
    import json

    from .certificate import certify_files

    m = result["metrics"]
    cert = certify_files(Path(out) / "rest.vtu", Path(out) / "deformed.vtu", bound_of(m),
                         solver_certified=m.get("solver_certified"))
    add = {"certified": bool(cert.certified), "certified_reason": cert.reason, "guarantee": cert.as_dict()}
    m.update(add)
    on_disk = json.loads((Path(out) / "metrics.json").read_text())
    on_disk.update(add)
    write_json(Path(out) / "metrics.json", on_disk)
    return cert

