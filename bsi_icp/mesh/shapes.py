"""Surfaces the project generates itself: icospheres, elongated blobs and the demo pair.

The demo pair is a smooth elongated shape S and a copy T that is bent, twisted, uniformly
scaled, moved and perturbed by noise. T keeps S's connectivity, so vertex i of T corresponds
to vertex i of S (exact ground truth).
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
