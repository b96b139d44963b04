"""Per-vertex maps of a registration, written with the deformed source for ParaView and MeshLab.

For source vertex i with rest position x_i (aligned) and deformed position Φ(x_i):

* ``distance``: |Φ(x_i) − c_i|, c_i the closest point of the target surface (its nearest
  point for a point-cloud target), in the target's units;
* ``scaled_distortion``: max(σ1/s, s/σ3) of the cage tet holding x_i (the bound k applies to
  it), −1 where that tet is flipped or x_i lies in no tet;
* ``in_cage``: 1 where x_i lies in a cage tet (its image is certified by the cage map), 0 where
  it follows the moving-least-squares extension;
* ``confidence``: the correspondence confidence of each vertex, once matching computes one;
  written when given.
"""

from __future__ import annotations

import numpy as np


def vertex_maps(rest: np.ndarray, deformed: np.ndarray, cage_V: np.ndarray, cage_T: np.ndarray,
                tet_scaled: np.ndarray, target_index, confidence: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The fields of the module doc, each ``(n,)``. ``rest``/``deformed (n, 3)`` the aligned and
    the deformed source, ``tet_scaled (m,)`` the scaled distortion per cage tet (inf: flipped),
    ``target_index`` a mesh.closest.SurfaceIndex of the target."""
    from ..mesh.embedding import locate

    tet, _ = locate(cage_V, cage_T, rest)
    inside = tet >= 0
    per = np.full(len(rest), -1.0)
    s = np.asarray(tet_scaled, dtype=float)[tet[inside]]
    per[inside] = np.where(np.isfinite(s), s, -1.0)
    out = {"distance": target_index.query(deformed).dist, "scaled_distortion": per,
           "in_cage": inside.astype(np.uint8)}
    if confidence is not None:
        out["confidence"] = np.asarray(confidence, dtype=float)
    return out
