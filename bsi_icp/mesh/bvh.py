"""Exact closest points on a triangle mesh by a bounding-volume hierarchy, in float64.

``build(V, F)`` splits the triangles top-down at the median centroid along the longest axis
of their centroids' box, down to leaves of at most ``LEAF`` triangles. The nodes are stored in
depth-first order (a parent before its children), so ``refit`` recomputes every box for moved
vertices in one backward pass without changing the tree: a surface that deforms keeps its
hierarchy (the boxes stay bounding, only looser). Each triangle's corners are copied into one
row, in the leaves' order, so a leaf reads contiguous memory.

``query(P)`` visits, for each point, the nodes whose box is nearer than the best triangle so
far: it walks down the nearer child and stacks the farther one with its box's distance, so a
stacked box is skipped without being measured again. With ``radius``, only the boxes nearer
than it; with ``hint``, a triangle per point (the one it matched at the last ICP iteration)
whose distance is the bound from the start. The closest point
of a triangle is Ericson's ("Real-Time Collision Detection", 5.1.5): the Voronoi region of
p among the corners, edges and face; a degenerate triangle (no face region) falls back to
its nearest clamped edge. Of equidistant triangles the one found first is kept.

Queries run on one thread: split between two (numba's threads, or Python threads around a
``nogil`` kernel) they took as long on the human test pair's ICP iterations, and the steps'
PARDISO solves after them twice as long. ``scripts/bench_closest.py`` compares them with
open3d's ``RaycastingScene``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

LEAF = 4


@dataclass
class Hierarchy:
    """Nodes in depth-first order: ``lo, hi (k, 3)`` boxes, ``left, right (k,)`` children
    (−1 at a leaf), ``start, count (k,)`` the leaf's triangles ``order[start:start + count]``;
    ``corners (m, 9)``: triangle ``order[j]``'s three corners in row j (the leaves' triangles
    side by side in memory); ``row (m,)``: the row of each triangle, the inverse of ``order``."""

    corners: np.ndarray
    lo: np.ndarray
    hi: np.ndarray
    left: np.ndarray
    right: np.ndarray
    start: np.ndarray
    count: np.ndarray
    order: np.ndarray
    row: np.ndarray | None = None   # computed from ``order`` when not given

    def __post_init__(self):
        if self.row is None:
            self.row = np.empty_like(self.order)
            self.row[self.order] = np.arange(len(self.order))


def build(V: np.ndarray, F: np.ndarray, leaf: int = LEAF) -> Hierarchy:
    """The hierarchy of the triangles ``F (m, 3)`` over ``V (n, 3)``; ``m ≥ 1``."""
    V = np.ascontiguousarray(V, dtype=np.float64)
    F = np.ascontiguousarray(F, dtype=np.int64)
    left, right, start, count, order, k = _build(np.ascontiguousarray(V[F].mean(axis=1)), leaf)
    h = Hierarchy(np.empty((len(F), 9)), np.empty((k, 3)), np.empty((k, 3)), left[:k].copy(), right[:k].copy(),
                  start[:k].copy(), count[:k].copy(), order)
    _refit(V, F, h.left, h.right, h.start, h.count, h.order, h.corners, h.lo, h.hi)
    return h


def refit(h: Hierarchy, V: np.ndarray, F: np.ndarray) -> Hierarchy:
    """The same tree with its corners and boxes recomputed for the moved vertices ``V (n, 3)``."""
    out = Hierarchy(np.empty_like(h.corners), np.empty_like(h.lo), np.empty_like(h.hi), h.left, h.right,
                    h.start, h.count, h.order, h.row)
    _refit(np.ascontiguousarray(V, dtype=np.float64), np.ascontiguousarray(F, dtype=np.int64),
           h.left, h.right, h.start, h.count, h.order, out.corners, out.lo, out.hi)
    return out


def query(h: Hierarchy, P: np.ndarray, radius: float | None = None, hint: np.ndarray | None = None):
    """Closest points of ``P (q, 3)`` on the triangles: ``(face (q,), bary (q, 3), points (q, 3),
    dist (q,))`` with points = Σ_k bary[:, k] V[F[face, k]]. ``radius``: only triangles within
    it are looked for; a point with none has face −1, dist inf (and bary, points undefined).
    ``hint (q,)``: a triangle per point (−1: none), whose distance starts the search's bound,
    so a near one (the last match of a moving point) prunes most boxes. The result is the
    same closest point whatever the hint; of equidistant triangles the hint is kept."""
    P = np.ascontiguousarray(P, dtype=np.float64).reshape(-1, 3)
    q = len(P)
    rows = np.zeros(0, np.int64)
    if hint is not None:
        hint = np.asarray(hint, dtype=np.int64).reshape(-1)
        if len(hint) != q:
            raise ValueError(f"query: {len(hint)} hints for {q} points")
        rows = np.where(hint >= 0, h.row[np.maximum(hint, 0)], -1)
    face = np.empty(q, np.int64)
    bary = np.empty((q, 3))
    pts = np.empty((q, 3))
    d2 = np.empty(q)
    bound = np.inf if radius is None else float(np.nextafter(float(radius) ** 2, np.inf))
    args = (h.corners, h.lo, h.hi, h.left, h.right, h.start, h.count, h.order, P, bound, face, bary, pts, d2, rows)
    _query(*args)
    return face, bary, pts, np.sqrt(d2)


@njit(cache=True)
def _build(C, leaf):
    """Top-down median splits of the centroids ``C (m, 3)``; nodes numbered in depth-first order."""
    m = len(C)
    cap = 2 * m + 1   # a binary tree with at most m leaves
    left = np.full(cap, -1, np.int64)
    right = np.full(cap, -1, np.int64)
    start = np.zeros(cap, np.int64)
    count = np.zeros(cap, np.int64)
    order = np.arange(m)
    # explicit stack of (node, first, end); the right child is pushed first, so the left one,
    # popped next, takes the next number: every child is numbered after its parent
    stack = np.empty((64 + 2 * int(np.log2(m + 1)) + 2, 3), np.int64)
    stack[0, 0], stack[0, 1], stack[0, 2] = 0, 0, m
    top = 1
    k = 1
    while top > 0:
        top -= 1
        node, a, b = stack[top, 0], stack[top, 1], stack[top, 2]
        if b - a <= leaf:
            start[node], count[node] = a, b - a
            continue
        lo = np.full(3, np.inf)
        hi = np.full(3, -np.inf)
        for i in range(a, b):
            for d in range(3):
                c = C[order[i], d]
                lo[d] = min(lo[d], c)
                hi[d] = max(hi[d], c)
        axis = np.argmax(hi - lo)
        seg = order[a:b].copy()
        order[a:b] = seg[np.argsort(C[seg, axis], kind="mergesort")]
        mid = (a + b) // 2
        l_node, r_node = k, k + 1
        k += 2
        left[node], right[node] = l_node, r_node
        stack[top, 0], stack[top, 1], stack[top, 2] = r_node, mid, b
        stack[top + 1, 0], stack[top + 1, 1], stack[top + 1, 2] = l_node, a, mid
        top += 2
    return left, right, start, count, order, k


@njit(cache=True)
def _refit(V, F, left, right, start, count, order, corners, lo, hi):
    """The corners in tree order, then every node's box, children before parents (nodes are in
    depth-first order)."""
    for j in range(len(order)):
        for c in range(3):
            for d in range(3):
                corners[j, 3 * c + d] = V[F[order[j], c], d]
    for node in range(len(left) - 1, -1, -1):
        if left[node] < 0:
            for d in range(3):
                lo[node, d] = np.inf
                hi[node, d] = -np.inf
            for j in range(start[node], start[node] + count[node]):
                for c in range(3):
                    for d in range(3):
                        lo[node, d] = min(lo[node, d], corners[j, 3 * c + d])
                        hi[node, d] = max(hi[node, d], corners[j, 3 * c + d])
        else:
            a, b = left[node], right[node]
            for d in range(3):
                lo[node, d] = min(lo[a, d], lo[b, d])
                hi[node, d] = max(hi[a, d], hi[b, d])


@njit(cache=True, inline="always")
def _box_d2(lo, hi, node, p0, p1, p2):
    e0 = max(lo[node, 0] - p0, 0.0, p0 - hi[node, 0])
    e1 = max(lo[node, 1] - p1, 0.0, p1 - hi[node, 1])
    e2 = max(lo[node, 2] - p2, 0.0, p2 - hi[node, 2])
    return e0 * e0 + e1 * e1 + e2 * e2


@njit(cache=True, inline="always")
def _triangle(X, j, p0, p1, p2, out):
    """Closest point of p on the triangle of row j of ``X`` (corners a, b, c): writes
    (u, v, w, x, y, z, d²) into ``out`` (Ericson)."""
    a0, a1, a2 = X[j, 0], X[j, 1], X[j, 2]
    b0, b1, b2 = X[j, 3], X[j, 4], X[j, 5]
    c0, c1, c2 = X[j, 6], X[j, 7], X[j, 8]
    ab0, ab1, ab2 = b0 - a0, b1 - a1, b2 - a2
    ac0, ac1, ac2 = c0 - a0, c1 - a1, c2 - a2
    ap0, ap1, ap2 = p0 - a0, p1 - a1, p2 - a2
    d1 = ab0 * ap0 + ab1 * ap1 + ab2 * ap2
    d2 = ac0 * ap0 + ac1 * ap1 + ac2 * ap2
    bp0, bp1, bp2 = p0 - b0, p1 - b1, p2 - b2
    d3 = ab0 * bp0 + ab1 * bp1 + ab2 * bp2
    d4 = ac0 * bp0 + ac1 * bp1 + ac2 * bp2
    cp0, cp1, cp2 = p0 - c0, p1 - c1, p2 - c2
    d5 = ab0 * cp0 + ab1 * cp1 + ab2 * cp2
    d6 = ac0 * cp0 + ac1 * cp1 + ac2 * cp2
    va = d3 * d6 - d5 * d4
    vb = d5 * d2 - d1 * d6
    vc = d1 * d4 - d3 * d2
    u, v, w = 0.0, 0.0, 0.0
    found = True
    if d1 <= 0.0 and d2 <= 0.0:
        u = 1.0
    elif d3 >= 0.0 and d4 <= d3:
        v = 1.0
    elif d6 >= 0.0 and d5 <= d6:
        w = 1.0
    elif vc <= 0.0 and d1 >= 0.0 and d3 <= 0.0 and d1 - d3 != 0.0:
        s = d1 / (d1 - d3)
        u, v = 1.0 - s, s
    elif vb <= 0.0 and d2 >= 0.0 and d6 <= 0.0 and d2 - d6 != 0.0:
        s = d2 / (d2 - d6)
        u, w = 1.0 - s, s
    elif va <= 0.0 and d4 - d3 >= 0.0 and d5 - d6 >= 0.0 and (d4 - d3) + (d5 - d6) != 0.0:
        s = (d4 - d3) / ((d4 - d3) + (d5 - d6))
        v, w = 1.0 - s, s
    else:
        den = va + vb + vc
        if den != 0.0 and np.isfinite(den):
            v, w = vb / den, vc / den
            u = 1.0 - v - w
        else:
            found = False
    if not found:   # degenerate triangle: the best of its three clamped edges
        best = np.inf
        for e in range(3):
            f = (e + 1) % 3
            i0, i1, i2 = X[j, 3 * e], X[j, 3 * e + 1], X[j, 3 * e + 2]
            e0, e1, e2 = X[j, 3 * f] - i0, X[j, 3 * f + 1] - i1, X[j, 3 * f + 2] - i2
            ee = max(e0 * e0 + e1 * e1 + e2 * e2, 1e-300)
            s = min(max(((p0 - i0) * e0 + (p1 - i1) * e1 + (p2 - i2) * e2) / ee, 0.0), 1.0)
            q0, q1, q2 = i0 + s * e0 - p0, i1 + s * e1 - p1, i2 + s * e2 - p2
            dd = q0 * q0 + q1 * q1 + q2 * q2
            if dd < best:
                best = dd
                u, v, w = 0.0, 0.0, 0.0
                if e == 0:
                    u, v = 1.0 - s, s
                elif e == 1:
                    v, w = 1.0 - s, s
                else:
                    w, u = 1.0 - s, s
    x = u * a0 + v * b0 + w * c0
    y = u * a1 + v * b1 + w * c1
    z = u * a2 + v * b2 + w * c2
    out[0], out[1], out[2] = u, v, w
    out[3], out[4], out[5] = x, y, z
    out[6] = (x - p0) * (x - p0) + (y - p1) * (y - p1) + (z - p2) * (z - p2)


@njit(cache=True, inline="always")
def _one(X, lo, hi, left, right, start, count, order, P, bound, face, bary, pts, d2, i, stack, sd, tri, best, hint):
    """The closest triangle of point i: depth first, the nearer child first, skipping the boxes
    no nearer than the best triangle so far (at first, than ``bound``, a squared distance, or
    than the triangle in row ``hint`` of ``X`` where it is ≥ 0)."""
    p0, p1, p2 = P[i, 0], P[i, 1], P[i, 2]
    bd = bound
    bj = -1
    if hint >= 0:   # a triangle's distance bounds the closest one's: the search prunes from it
        _triangle(X, hint, p0, p1, p2, tri)
        if tri[6] < bd:
            bd, bj = tri[6], hint
            for c in range(6):
                best[c] = tri[c]
    top = 1
    stack[0] = 0
    sd[0] = _box_d2(lo, hi, 0, p0, p1, p2)
    while top > 0:
        top -= 1
        if sd[top] >= bd:
            continue
        node = stack[top]
        while left[node] >= 0:   # down the nearer child, the farther one stacked with its distance
            a, b = left[node], right[node]
            da, db = _box_d2(lo, hi, a, p0, p1, p2), _box_d2(lo, hi, b, p0, p1, p2)
            if da > db:
                a, b, da, db = b, a, db, da
            if db < bd:
                stack[top] = b
                sd[top] = db
                top += 1
            if da >= bd:
                node = -1
                break
            node = a
        if node < 0:
            continue
        for j in range(start[node], start[node] + count[node]):
            _triangle(X, j, p0, p1, p2, tri)
            if tri[6] < bd:
                bd, bj = tri[6], j
                for c in range(6):
                    best[c] = tri[c]
    if bj < 0:   # nothing within the bound
        face[i] = -1
        d2[i] = np.inf
        return
    face[i] = order[bj]
    bary[i, 0], bary[i, 1], bary[i, 2] = best[0], best[1], best[2]
    pts[i, 0], pts[i, 1], pts[i, 2] = best[3], best[4], best[5]
    d2[i] = bd


@njit(cache=True)
def _query(X, lo, hi, left, right, start, count, order, P, bound, face, bary, pts, d2, hint):
    stack = np.empty(256, np.int64)
    sd = np.empty(256)
    tri, best = np.empty(7), np.empty(6)
    for i in range(len(P)):
        _one(X, lo, hi, left, right, start, count, order, P, bound, face, bary, pts, d2, i, stack, sd, tri, best,
             hint[i] if len(hint) else -1)
