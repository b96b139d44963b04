"""What a registration certifies, measured on its result and again on the files it wrote.

bsi-ICP claims, for its final cage map U with bound k and global scale s, per-tet injectivity
(det A_j > 0) and max(σ1/s, s/σ3) ≤ k on every tet, and that every source vertex lies in a
tet (coverage 1) unless ``extrapolate`` is set. The baseline claims no bound: its
certificate checks the tets' orientation only and is reported, not enforced.
"""

from __future__ import annotations

import json
from pathlib import Path

from ..certificate import Bound, Certificate, certify, certify_files

__all__ = ["bound_of", "certify", "surface_measures", "certify_saved", "enforced"]


def bound_of(cfg, state) -> Bound:
    """The bound the run claims: scaled isometric (k⁽ⁿ⁾ of the last iteration, its s) for bsi."""
    if cfg.method == "bsi":
        return Bound("scaled_isometric", k=float(state.k), s=float(state.scale))
    return Bound("none")


def enforced(cert: Certificate) -> bool:
    """Whether a failed certificate fails the run (a bound was claimed)."""
    return cert.bound != "none"


def surface_measures(cert: Certificate) -> dict:
    """The flat metrics of a certificate (metrics.json, the sweep store, reports)."""
    return {"certified": bool(cert.certified), "certified_reason": cert.reason, "coverage": cert.coverage,
            "uncovered_vertices": cert.uncovered, "surface_folds": cert.surface_folds,
            "self_intersections_new": cert.self_intersections_new,
            "surface_normals_reversed": cert.normals_reversed, "guarantee": cert.as_dict()}


def certify_saved(res, out: Path) -> Certificate:
    """The certificate of a saved registration, recomputed from the files in ``out``
    (cage_rest.vtu, cage_deformed.vtu, cage_source.vtu, the deformed surface) and the source
    file, for the bound the result claims; written into ``out/metrics.json`` (which then
    holds the recomputed measures) and into ``res.metrics``."""
    from ..atomic import write_json

    out = Path(out)
    m = res.metrics
    bound = Bound("scaled_isometric", k=m["k_final"], s=m["scale"]) if res.method == "bsi" else Bound("none")
    # the source is an input, not an output: its file, or the arrays it was given as
    source = res.source_path if res.source_path is not None else (res.source_V, res.source_F)
    cert = certify_files(out / "cage_rest.vtu", out / "cage_deformed.vtu", bound, source=source,
                         source_cage=out / "cage_source.vtu", deformed_surface=out / res.deformed_filename,
                         require_coverage=not res.config.get("extrapolate", False),
                         solver_certified=m.get("solver_certified"))
    m.update(surface_measures(cert))
    on_disk = json.loads((out / "metrics.json").read_text())
    on_disk.update(surface_measures(cert))
    write_json(out / "metrics.json", on_disk)
    return cert
