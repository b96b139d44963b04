"""Alignment hypotheses, judged by a short bounded non-rigid run instead of by rigid fit alone.

A rigid fit cannot tell an articulated pose from a flipped one: a camel with its legs forward
may fit its own upside-down copy more closely than itself. So each candidate similarity M_h is
scored by what bsi-ICP makes of it: a few iterations at a small bound (k ≤ 1.3) on a coarse
cage, from S aligned by M_h, with the run's correspondences (and automatic landmarks, whose
residuals a wrong hypothesis cannot remove). The score is the fit energy at the end of that run
(the same normalized f_fit as the loop's, landmarks included); the lowest wins. A run that
scores above twice the best after its first iteration stops there (``ShortRun.prune``): an
upside-down start scores about twenty times the right one on the camel gallop. When a single run
is left, it stops there too: it is chosen whatever it scores later (the teeth pairs, where the
identity scores 65-630 times the similarity fit at the probe).

Candidates: ``identity`` (scans already in one frame: sequences, one patient, one scanner), the
configured ``align`` method's result (``similarity``: the best PCA frame; ``global``: FPFH +
RANSAC against it), and ``matches``: the rotation and translation that best fit the automatic
landmarks (trimmed least squares) at the scale √(area T / area S), which bending limbs keep.
Only candidates within 2° in rotation, 1 % in scale and 0.5 % of the diagonal in translation
count as one (run once, the first in candidate order standing for both): a similarity fit
8.8° from the identity can end a registration markedly closer (the human test pair:
gt 0.0072 from its similarity fit, 0.0118 from the identity, docs/registration.md).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from ..sv.polar import closest_rotation
from .align import umeyama


@dataclass(frozen=True)
class ShortRun:
    """The run that scores a hypothesis: ``iterations`` of bsi-ICP with k up to ``k_max`` on an
    enclosing cage of at most ``cage_tets`` tets."""

    iterations: int = 4
    k_max: float = 1.3
    cage_tets: int = 1000
    probe: int = 1        # every run's first iterations, after which the clearly worse stop
    prune: float = 2.0    # a run scoring above this many times the best at the probe stops there


SHORT_RUN = ShortRun()


@dataclass
class Hypothesis:
    """``name``, ``matrix (4, 4)`` [s R | t] source → rest-cage frame, ``score`` (the short run's
    fit energy after ``iterations``; NaN until run), ``probe_score`` (after the probe's
    iterations) and ``same_as`` (the name of the candidate it duplicates)."""

    name: str
    matrix: np.ndarray
    score: float = float("nan")
    same_as: str | None = None
    iterations: int = 0        # the iterations of its short run the score is after
    probe_score: float = float("nan")


@dataclass
class Ranking:
    """The hypotheses tried (in candidate order), the ``chosen`` one's index, ``margin``
    = score(runner-up) / score(chosen) − 1 (inf with a single distinct candidate) and the
    rotation angle between the two: a small margin between starts far apart is an ambiguity
    (``ambiguous``), between nearby starts it is not."""

    tried: list[Hypothesis] = field(default_factory=list)
    chosen: int = 0
    margin: float = float("inf")
    runner_up_angle: float | None = None   # degrees between the chosen and the runner-up rotations

    @property
    def best(self) -> Hypothesis:
        return self.tried[self.chosen]

    @property
    def ambiguous(self) -> bool:
        """A runner-up within 10 % of the chosen score and more than 30° away from it."""
        return self.margin < 0.1 and self.runner_up_angle is not None and self.runner_up_angle > 30.0

    def summary(self) -> dict:
        """The JSON form written into metrics.json (``alignment_hypotheses``)."""
        return {"chosen": self.best.name, "margin": None if not np.isfinite(self.margin) else float(self.margin),
                "runner_up_angle": self.runner_up_angle, "ambiguous": self.ambiguous,
                "tried": [{"name": h.name, "score": None if not np.isfinite(h.score) else float(h.score),
                           "iterations": h.iterations, "same_as": h.same_as} for h in self.tried]}


def matches_similarity(X: np.ndarray, Y: np.ndarray, scale: float | None = None, trim: float = 2.5,
                       rounds: int = 5) -> np.ndarray:
    """Similarity ``(4, 4)`` with Y ≈ s R X + t by least squares over matched points ``X, Y (L, 3)``,
    refitted ``rounds`` times without the pairs whose residual exceeds ``trim`` × the median.
    ``scale``: s fixed (then R, t by least squares), e.g. √(area T / area S), which an
    articulated pair keeps while its limbs, bent, shrink the least-squares s."""
    keep = np.ones(len(X), bool)
    M = np.eye(4)
    for _ in range(rounds):
        s, R, t = umeyama(X[keep], Y[keep])
        if scale is not None:   # R does not depend on s; t follows the centroids
            s, t = scale, Y[keep].mean(axis=0) - scale * R @ X[keep].mean(axis=0)
        M[:3, :3], M[:3, 3] = s * R, t
        r = np.linalg.norm(X @ M[:3, :3].T + M[:3, 3] - Y, axis=1)
        new = r <= trim * np.median(r) + 1e-300
        if new.sum() < 3 or np.array_equal(new, keep):
            break
        keep = new
    return M


def _angle(A: np.ndarray, B: np.ndarray) -> float:
    """Degrees between the rotations of two similarities ``(4, 4)``."""
    sa, sb = np.cbrt(np.linalg.det(A[:3, :3])), np.cbrt(np.linalg.det(B[:3, :3]))
    Ra, Rb = closest_rotation(np.stack([A[:3, :3] / sa, B[:3, :3] / sb]))
    return float(np.degrees(np.arccos(np.clip((np.trace(Ra.T @ Rb) - 1) / 2, -1.0, 1.0))))


def _close(A: np.ndarray, B: np.ndarray, diag: float) -> bool:
    """Within 2° in rotation, 1 % in scale and 0.5 % of ``diag`` in translation."""
    ratio = np.cbrt(np.linalg.det(A[:3, :3]) / np.linalg.det(B[:3, :3]))
    return _angle(A, B) < 2.0 and abs(ratio - 1) < 0.01 and np.linalg.norm(A[:3, 3] - B[:3, 3]) < 0.005 * diag


def rank(candidates: list[Hypothesis], short_run: Callable[[np.ndarray], Callable[[int], float]], diag: float,
         settings: ShortRun | None = None) -> Ranking:
    """Score each distinct candidate by its short run and choose the lowest score.

    Every run first takes ``settings.probe`` iterations; those scoring above ``settings.prune``
    times the best then stop (their score is the probe's), the others go on to
    ``settings.iterations`` unless only one is left.

    Parameters
    ----------
    candidates : the hypotheses, in order of preference on a tie
    short_run : ``short_run(matrix (4, 4))`` starts the short bounded run from S aligned by the
        matrix and returns ``advance(n) -> fit energy`` after n iterations in all
    diag : the diagonal the translation tolerance of duplicates refers to
    settings : the probe and prune settings (default ``SHORT_RUN``)

    Returns
    -------
    Ranking
    """
    cfg = settings or SHORT_RUN
    out = Ranking(tried=list(candidates))
    runs = {}
    for i, h in enumerate(out.tried):
        dup = next((g for g in out.tried[:i] if g.same_as is None and _close(g.matrix, h.matrix, diag)), None)
        if dup is not None:
            h.same_as = dup.name
        elif len(candidates) > 1:
            runs[i] = short_run(h.matrix)
            h.probe_score = h.score = float(runs[i](cfg.probe))
            h.iterations = cfg.probe
    if runs:
        best = min(out.tried[i].probe_score for i in runs)
        going = [i for i in runs if out.tried[i].probe_score <= cfg.prune * best]
        # a lone survivor is chosen whatever its later score: its run stops at the probe too
        if len(going) > 1 and cfg.iterations > cfg.probe:
            for i in going:
                out.tried[i].score, out.tried[i].iterations = float(runs[i](cfg.iterations)), cfg.iterations
    for h in out.tried:
        if h.same_as is not None:
            dup = next(g for g in out.tried if g.name == h.same_as)
            h.score, h.probe_score, h.iterations = dup.score, dup.probe_score, dup.iterations
    distinct = [i for i, h in enumerate(out.tried) if h.same_as is None]
    if len(distinct) > 1:
        done = max(out.tried[i].iterations for i in distinct)
        # the runs that went on, by their final score, then the stopped ones by their probe's
        order = sorted(distinct, key=lambda i: (out.tried[i].iterations != done, out.tried[i].score, i))
        out.chosen = order[0]
        a, b = out.tried[order[0]], out.tried[order[1]]
        # a runner-up stopped at the probe is compared at the probe
        first, second = (a.score, b.score) if b.iterations == a.iterations else (a.probe_score, b.probe_score)
        out.margin = float(second / first - 1.0) if first > 0 else float("inf")
        out.runner_up_angle = _angle(a.matrix, b.matrix)
    return out
