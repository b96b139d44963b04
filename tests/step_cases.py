"""Step problems shared by the backend tests: a bent bar with handles, in every space, and a
twisted bar for Algorithm 2."""

import numpy as np

from bsi_icp.mesh.generate import bar
from bsi_icp.sv import problem as pb
from bsi_icp.sv.polar import closest_rotation
from bsi_icp.sv.spaces import Space
from bsi_icp.mesh.tetmesh import TetMesh


def instance(energy, space, hard=True, angle=30.0):
    V, T = bar(6, 2, 2)
    mesh = TetMesh(V, T)
    fixed = np.flatnonzero(V[:, 0] <= 0.5)
    moved = np.flatnonzero(V[:, 0] >= 5.5)
    th = np.deg2rad(angle)
    R = np.array([[1, 0, 0], [0, np.cos(th), -np.sin(th)], [0, np.sin(th), np.cos(th)]])
    c = V[moved].mean(0)
    tgt = (V[moved] - c) @ R.T + c + [-0.2, 0.0, 0.5]
    h = pb.Handles(np.r_[fixed, moved], np.r_[V[fixed], tgt], hard=hard, weight=10.0)
    tmpl = pb.build(mesh, energy, space, h)
    # rotations of a bent map, so that the lower sets are not all R = I
    U = V.copy()
    U[:, 2] += 0.02 * V[:, 0] ** 2
    return tmpl.round(closest_rotation(mesh.jacobians(U)))


CASES = [("aaap", Space("bi", 1.4), True), ("aaap", Space("bsi", 1.2), True), ("arap", Space("bsi", 1.5), False),
         ("arap", Space("bcd", 1.6), True), ("lscm", Space("none"), True), ("l1cm", Space("bsi", 1.4), True),
         ("eqc", Space("eqc", 3.0), True), ("dirichlet", Space("bi", 1.5), False)]


def twisted_bar(nx=8, angle=60.0, lift=2.0):
    """A bar whose far end is turned by ``angle`` about x and moved by (−1, 0, lift) while the
    near end is held: the mesh and its handles."""
    V, T = bar(nx, 2, 2)
    mesh = TetMesh(V, T)
    fixed = np.flatnonzero(V[:, 0] <= 0.5)
    moved = np.flatnonzero(V[:, 0] >= nx - 0.5)
    th = np.deg2rad(angle)
    R = np.array([[1, 0, 0], [0, np.cos(th), -np.sin(th)], [0, np.sin(th), np.cos(th)]])
    c = V[moved].mean(0)
    tgt = (V[moved] - c) @ R.T + c + [-1.0, 0.0, lift]
    return mesh, pb.Handles(np.r_[fixed, moved], np.r_[V[fixed], tgt])
