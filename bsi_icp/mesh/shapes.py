"""Surfaces the project generates itself: icospheres, elongated blobs, capsules and pairs.

Each pair is a shape S and a copy T of S deformed, uniformly scaled, moved and perturbed by
noise; T keeps S's connectivity, so vertex i of T corresponds to vertex i of S (exact ground
truth). ``demo_pair``: a blob and a gently bent, twisted copy (the tests' small pair).
``limb_pair`` (``bsi-icp demo``): a capsule and a copy bent at a joint by a large angle with
the part beyond the joint stretched.
"""

from __future__ import annotations

import numpy as np


def icosphere(subdivisions: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Unit icosphere: ``V (n, 3)``, ``F (m, 3)`` outward oriented (n = 10·4^s + 2)."""
    t = (1.0 + 5 ** 0.5) / 2.0
    V = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], dtype=float)
    F = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    V /= np.linalg.norm(V, axis=1, keepdims=True)
    for _ in range(subdivisions):
        E = np.sort(np.concatenate([F[:, [0, 1]], F[:, [1, 2]], F[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(E, axis=0, return_inverse=True)
        mid = V[uniq].mean(axis=1)
        mid /= np.linalg.norm(mid, axis=1, keepdims=True)
        m = len(F)
        a, b, c = (len(V) + inv.ravel()[i * m:(i + 1) * m] for i in range(3))  # mids of 01, 12, 20
        V = np.vstack([V, mid])
        F = np.concatenate([np.c_[F[:, 0], a, c], np.c_[a, F[:, 1], b], np.c_[c, b, F[:, 2]], np.c_[a, b, c]])
    return V, F


def blob(subdivisions: int = 4, length: float = 3.0, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """An elongated, slightly asymmetric closed surface along x (length ``length``, radius ~0.6)."""
    V, F = icosphere(subdivisions)
    rng = np.random.default_rng(seed)
    x, y, z = V.T
    bumps = 1.0 + 0.15 * np.sin(3 * x + rng.uniform(0, 6)) * np.cos(2 * y) + 0.1 * np.sin(4 * z + 1.0)
    V = np.c_[x * length / 2, 0.6 * y * bumps, 0.5 * z * bumps * (1.0 + 0.25 * x)]
    return V, F


def bend(V: np.ndarray, curvature: float = 0.5, twist: float = 0.4) -> np.ndarray:
    """Bend a shape along x into an arc of the given curvature and twist it about x (rad/unit)."""
    x, y, z = V.T
    a = twist * x
    y, z = y * np.cos(a) - z * np.sin(a), y * np.sin(a) + z * np.cos(a)
    if curvature == 0:
        return np.c_[x, y, z]
    th = curvature * x
    r = 1.0 / curvature
    return np.c_[(r - z) * np.sin(th), y, r - (r - z) * np.cos(th)]


def demo_pair(seed: int = 0, subdivisions: int = 4, noise: float = 0.002, scale: float = 1.15):
    """(S_V, S_F, T_V, T_F): S a blob, T = noise + similarity(bend(S)), same connectivity."""
    rng = np.random.default_rng(seed)
    SV, F = blob(subdivisions, seed=seed)
    TV = bend(SV, curvature=0.45, twist=0.35)
    ang = np.deg2rad(20.0)
    R = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    TV = scale * TV @ R.T + np.array([0.3, -0.2, 0.1])
    diag = np.linalg.norm(np.ptp(TV, axis=0))
    TV = TV + rng.normal(scale=noise * diag, size=TV.shape)
    return SV, F, TV, F.copy()


def capsule(length: float = 4.0, radius: float = 0.4, rings: int = 48, sectors: int = 32,
            cap_rings: int = 6, flat: float = 0.8) -> tuple[np.ndarray, np.ndarray]:
    """A closed capsule along x: a cylinder of ``length`` with hemispherical end caps.

    The cross-section is an ellipse of half-axes ``radius`` (y) and ``flat·radius`` (z), so the
    shape has no rotational symmetry about its axis. ``rings`` rings of ``sectors`` vertices on
    the cylinder, ``cap_rings − 1`` more on each cap and one pole per end:
    ``V (n, 3)`` with n = sectors·(rings + 2·(cap_rings − 1)) + 2, ``F (2n − 4, 3)`` outward oriented.
    """
    a = np.linspace(0.0, np.pi / 2, cap_rings + 1)[1:-1]       # cap latitudes, pole and equator excluded
    half = length / 2
    xs = np.concatenate([-half - radius * np.cos(a), np.linspace(-half, half, rings), half + radius * np.cos(a[::-1])])
    rs = np.concatenate([np.sin(a), np.ones(rings), np.sin(a[::-1])])
    t = np.linspace(0.0, 2 * np.pi, sectors, endpoint=False)
    nr = len(xs)
    ring = np.c_[np.repeat(xs, sectors), radius * np.outer(rs, np.cos(t)).ravel(),
                 flat * radius * np.outer(rs, np.sin(t)).ravel()]
    V = np.vstack([ring, [[-half - radius, 0, 0], [half + radius, 0, 0]]])
    i, j = np.meshgrid(np.arange(nr - 1), np.arange(sectors), indexing="ij")
    a0, a1 = i * sectors + j, i * sectors + (j + 1) % sectors
    b0, b1 = a0 + sectors, a1 + sectors
    quads = np.concatenate([np.c_[a0.ravel(), b0.ravel(), b1.ravel()], np.c_[a0.ravel(), b1.ravel(), a1.ravel()]])
    j = np.arange(sectors)
    p0, p1 = nr * sectors, nr * sectors + 1
    caps = np.concatenate([np.c_[np.full(sectors, p0), j, (j + 1) % sectors],
                           np.c_[np.full(sectors, p1), (nr - 1) * sectors + (j + 1) % sectors, (nr - 1) * sectors + j]])
    F = np.concatenate([quads, caps])
    # outward: the signed volume Σ v0·(v1 × v2)/6 is positive
    if np.einsum("ij,ij->i", V[F[:, 0]], np.cross(V[F[:, 1]], V[F[:, 2]])).sum() < 0:
        F = F[:, ::-1]
    return V, np.ascontiguousarray(F)


def _ramp(t: np.ndarray) -> np.ndarray:
    """Smoothstep h(t) = 3t² − 2t³ on [0, 1], 0 before, 1 after."""
    t = np.clip(t, 0.0, 1.0)
    return t * t * (3 - 2 * t)


def bend_at_joint(V: np.ndarray, joint: float = 0.4, width: float = 1.6, angle: float = 80.0,
                  stretch: float = 1.25) -> np.ndarray:
    """Bend a shape along x at a joint and stretch the part beyond it.

    With h the smoothstep of t = (x − joint + width/2)/width, the axis x is mapped to arc length
    g(x) = ∫ 1 + (stretch − 1) h, the tangent turns by φ(x) = angle·h in the x-z plane, and a
    point (x, y, z) goes to c(x) + y e_y + z n(x), c the curve with c' = g'(x)(cos φ, 0, sin φ),
    n = (−sin φ, 0, cos φ). Along the axis a point at height z is stretched by g' − z φ': the
    inner side of the joint is compressed and the outer one stretched, by at most
    1 ∓ |z| 1.5 angle/width (angle in radians).
    """
    V = np.asarray(V, dtype=float)
    x, y, z = V.T
    th = np.deg2rad(angle)
    grid = np.linspace(x.min() - 1e-9, x.max() + 1e-9, 4097)
    h = _ramp((grid - joint + width / 2) / width)
    phi = th * h
    dg = 1.0 + (stretch - 1.0) * h
    tx, tz = dg * np.cos(phi), dg * np.sin(phi)
    dx = np.diff(grid)
    cx = np.concatenate([[0.0], np.cumsum(0.5 * (tx[1:] + tx[:-1]) * dx)]) + grid[0]
    cz = np.concatenate([[0.0], np.cumsum(0.5 * (tz[1:] + tz[:-1]) * dx)])
    p = np.interp(x, grid, phi)
    return np.c_[np.interp(x, grid, cx) - z * np.sin(p), y, np.interp(x, grid, cz) + z * np.cos(p)]


def limb_pair(seed: int = 0, rings: int = 48, sectors: int = 32, angle: float = 80.0, stretch: float = 1.25,
              noise: float = 0.001, scale: float = 1.0, turn: float = 0.0, shift=(0.0, 0.0, 0.0)):
    """(S_V, S_F, T_V, T_F): S a tapered bumpy capsule (a limb), T = noise + similarity(bend_at_joint(S)).

    The joint turns the far part by ``angle`` degrees and stretches it by ``stretch`` along its
    axis, so no rigid or piecewise rigid map fits: the map must stretch. The similarity
    (``scale``, a rotation by ``turn`` degrees about z, then ``shift``) is the identity by
    default: S and T share a frame, the near part in place, like two scans of one pose of a
    scanner. ``seed`` sets the bumps' phases and the noise (``noise`` × diag(T), Gaussian).
    T keeps S's connectivity (exact ground truth).
    """
    rng = np.random.default_rng(seed)
    SV, F = capsule(length=4.0, radius=0.4, rings=rings, sectors=sectors)
    x, y, z = SV.T
    ph = rng.uniform(0, 2 * np.pi, 3)
    # tapered (thick near end to thin far end) so that no similarity maps the limb onto itself reversed
    r = (1.0 - 0.1 * x) * (1.0 + 0.08 * np.sin(2.1 * x + ph[0])
                           + 0.05 * np.sin(3 * np.arctan2(z, y) + ph[1]) * np.cos(1.3 * x + ph[2]))
    SV = np.c_[x, y * r, z * r]
    TV = bend_at_joint(SV, angle=angle, stretch=stretch)
    ang = np.deg2rad(turn)
    R = np.array([[np.cos(ang), -np.sin(ang), 0], [np.sin(ang), np.cos(ang), 0], [0, 0, 1]])
    TV = scale * TV @ R.T + np.asarray(shift, dtype=float)
    diag = np.linalg.norm(np.ptp(TV, axis=0))
    TV = TV + rng.normal(scale=noise * diag, size=TV.shape)
    return SV, F, TV, F.copy()
