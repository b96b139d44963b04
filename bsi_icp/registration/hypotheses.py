"""Alignment hypotheses, judged by a short bounded non-rigid run instead of by rigid fit alone.

A rigid fit cannot tell an articulated pose from a flipped one: a camel with its legs forward
may fit its own upside-down copy more closely than itself. So each candidate similarity M_h is
scored by what bsi-ICP makes of it: a few iterations at a small bound (k ≤ 1.3) on a coarse
cage, from S aligned by M_h, with the run's correspondences (and automatic landmarks, whose
residuals a wrong hypothesis cannot remove). The score is the fit energy at the end of that run
(the same normalized f_fit as the loop's, landmarks included); the lowest wins. A run that
scores above twice the best after its first iteration stops there (``ShortRun.prune``): an
upside-down start scores about twenty times the right one on the camel gallop. Of the starts
fitted to the data (the align method's, the matches'), one that started within
``ShortRun.basin`` (30°) in rotation of a fitted one scoring lower at the probe stops there
too: starts that near one another are one basin of the bounded ICP, whose runs end alike (the
human test pair: gt 0.00511 from the similarity fit, 0.00514 from the matches', 6.9° apart).
The identity (``Hypothesis.prior``) is not stopped so: the probe favours a fitted start, whose
fit is to the very closest points or landmarks that dominate the first iteration's energy, and
on camel gallop frames 01 → 03 and 06 → 01 the identity, 13 % and 46 % above the matches'
start at the probe, ends below it after the short run. When a single run is left, it stops
there too: it is chosen whatever it scores later (the teeth pairs, where the identity scores
65-630 times the similarity fit at the probe).

Candidates: ``identity`` (scans already in one frame: sequences, one patient, one scanner), the
configured ``align`` method's result (``similarity``: the best PCA frame; ``global``: FPFH +
RANSAC against it), and ``matches``: the rotation and translation that best fit the automatic
landmarks (trimmed least squares) at the scale √(area T / area S), which bending limbs keep.
Candidates within 2° in rotation, 1 % in scale and 0.5 % of the diagonal in translation count
as one start and are not even probed twice (the first in candidate order stands for both);
the others each take the probe, since within one basin the probe still tells which start
fits better.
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
    basin: float = 30.0   # degrees: a fitted start this near a fitted one scoring lower at the probe stops there


SHORT_RUN = ShortRun()


@dataclass
class Hypothesis:
    """``name``, ``matrix (4, 4)`` [s R | t] source → rest-cage frame, ``score`` (the short run's
    fit energy after ``iterations``; NaN until run), ``probe_score`` (after the probe's
    iterations), ``same_as`` (the name of the candidate it duplicates) and ``prior`` (a start
    not fitted to the data, the identity: exempt from the basin rule)."""

    name: str
    matrix: np.ndarray
    score: float = float("nan")
    same_as: str | None = None
    iterations: int = 0        # the iterations of its short run the score is after
    probe_score: float = float("nan")
    prior: bool = False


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
    basin: float = SHORT_RUN.basin          # degrees: the ranking's basin, which ``ambiguous`` reads

    @property
    def best(self) -> Hypothesis:
        return self.tried[self.chosen]

    @property
    def ambiguous(self) -> bool:
        """A runner-up within 10 % of the chosen score and in another basin (more than
        ``basin``, 30° by default, away from it)."""
        return self.margin < 0.1 and self.runner_up_angle is not None and self.runner_up_angle > self.basin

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
    times the best then stop (their score is the probe's), and so do the fitted ones (not
    ``prior``) started within ``settings.basin`` degrees of a fitted one scoring lower; the others
    go on to ``settings.iterations`` unless only one is left.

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
    out = Ranking(tried=list(candidates), basin=cfg.basin)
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
        going = []
        for i in sorted(runs, key=lambda i: (out.tried[i].probe_score, i)):   # the lowest fitted one of a basin goes on
            h = out.tried[i]
            if h.probe_score <= cfg.prune * best and (h.prior or all(
                    out.tried[j].prior or _angle(h.matrix, out.tried[j].matrix) >= cfg.basin for j in going)):
                going.append(i)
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
