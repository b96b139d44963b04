"""Small holes: found, fanned shut for the occupancy test, and a solid cage for a surface that
has them (mesh.holes, mesh.solid_cage)."""

from __future__ import annotations

import numpy as np
import pytest

from bsi_icp.errors import MeshError
from bsi_icp.mesh import embedding, holes, shapes
from bsi_icp.mesh.cage import _closed_volume, boundary_edges
from bsi_icp.mesh.solid_cage import solid_cage


def _holed(n_removed):
    V, F = shapes.icosphere(3)
    order = np.argsort(-V[F].mean(axis=1)[:, 2])       # faces from the top down
    return V, np.delete(F, order[:n_removed], axis=0)


def test_one_missing_face_is_a_small_hole_fanned_shut_with_its_orientation():
    V, F = _holed(1)
    assert boundary_edges(F) == 3 and holes.almost_closed(F)
    (hole,) = holes.boundary_holes(F)
    assert len(hole) == 3
    VC, FC = holes.close_small_holes(V, F)
    assert boundary_edges(FC) == 0 and len(VC) == len(V) + 1
    V0, F0 = shapes.icosphere(3)
    assert _closed_volume(VC, FC) == pytest.approx(_closed_volume(V0, F0), rel=1e-2)   # same sign: oriented alike


def test_a_large_opening_is_a_real_boundary():
    V, F = _holed(60)
    assert not holes.almost_closed(F) and holes.close_small_holes(V, F) is None
    with pytest.raises(MeshError, match="not only small holes"):
        solid_cage(V, F, target_tets=600)


def test_the_solid_cage_of_a_surface_with_small_holes_contains_every_vertex():
    V, F = _holed(2)
    CV, CT = solid_cage(V, F, target_tets=1500)
    tet, _ = embedding.locate(CV, CT, V)
    assert np.all(tet >= 0)
    centre, _ = embedding.locate(CV, CT, np.zeros((1, 3)))
    assert centre[0] >= 0                                 # the inside is filled, not only a shell
