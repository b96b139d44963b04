"""Repeated rows of an array, by one sort: duplicate vertices, faces shared by two tets,
edges in three or more faces.

``np.unique(X, axis=0)`` sorts a structured view of the rows; one lexsort of the columns is
several times faster, and rows of small non-negative integers (vertex ids) packed into one
int64 key sort faster still (a fifteenth of ``np.unique``'s time on a 16 000-tet cage's faces).
"""

from __future__ import annotations

import numpy as np


def _sorted(X: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(order (n,), same (n − 1,))``: a permutation that sorts the rows of ``X (n, d)`` so that
    equal rows are adjacent, and whether each sorted row equals the one before it."""
    X = np.asarray(X)
    n, d = X.shape
    bits = 63 // max(d, 1)
    if np.issubdtype(X.dtype, np.integer) and n and X.min() >= 0 and int(X.max()) < 2 ** bits:
        key = np.zeros(n, np.int64)
        for j in range(d):
            key = (key << bits) | X[:, j].astype(np.int64)
        order = np.argsort(key, kind="stable")
        ks = key[order]
        return order, ks[1:] == ks[:-1]
    order = np.lexsort(X.T[::-1])
    Xs = X[order]
    return order, np.all(Xs[1:] == Xs[:-1], axis=1)


def row_counts(X: np.ndarray) -> np.ndarray:
    """How often each distinct row of ``X (n, d)`` occurs, ``(u,)`` (the counts of
    ``np.unique(X, axis=0, return_counts=True)``, in an order of the rows' own)."""
    if len(X) == 0:
        return np.zeros(0, np.int64)
    _, same = _sorted(X)
    first = np.flatnonzero(np.r_[True, ~same])
    return np.diff(np.r_[first, len(X)])


def single_rows(X: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: the rows of ``X (n, d)`` that occur once."""
    if len(X) == 0:
        return np.zeros(0, bool)
    order, same = _sorted(X)
    repeated = np.zeros(len(X), bool)
    repeated[1:] |= same
    repeated[:-1] |= same
    out = np.empty(len(X), bool)
    out[order] = ~repeated
    return out
