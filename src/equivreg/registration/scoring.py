"""How well a pose fits, and the decision among poses: scores, ranking, the runner-up.

* :func:`alignment_score` — the trimmed mean nearest-neighbour distance (or point-to-plane
  distance) after a pose, both ways, so that neither cloud can hide inside a wrong pose of the other;
* :func:`select` — the best of many poses by that score, on at most ``SCORE_POINTS`` points;
* :func:`rank` — the kept pose (ties of surfaces broken by point distances), and the best pose at
  least ``DISTINCT_DEG`` away from it (:class:`Verified`).

Scores are rotation-invariant, so the choice stays equivariant.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from ..cloud import NearestNeighbours
from ..geometry import relative_angle_deg
from . import defaults

__all__ = ["scored_points", "alignment_score", "select", "rank", "Verified", "strided", "distinct_poses"]


def scored_points(cloud: np.ndarray, max_points: int = defaults.SCORE_POINTS) -> np.ndarray:
    """The points of ``cloud`` ``[N, 3]`` that :func:`select` and ``verify`` score it on: every
    ``⌈N / max_points⌉``-th one.

    >>> len(scored_points(np.zeros((10_000, 3)))), len(scored_points(np.zeros((100, 3))))
    (3334, 100)
    """
    return strided(cloud, len(cloud), max_points)


def strided(rows: np.ndarray, n: int, max_points: int) -> np.ndarray:
    """Every ``⌈n / max_points⌉``-th row (``n``: the cloud's size, the rows may be its normals)."""
    return rows[:: -(-n // max_points)]


def distinct_poses(rotations: np.ndarray, centres: np.ndarray, order: Sequence[int], count: int, shift: float) -> list[int]:
    """Up to ``count`` of the poses ``[K, 3, 3]`` taken in ``order``, each at least ``DISTINCT_DEG`` from
    every one kept before it or moving the source's centroid (``centres`` ``[K, 3]``: where each pose puts
    it) more than ``shift`` elsewhere."""
    cos_min = 1.0 + 2.0 * np.cos(np.radians(defaults.DISTINCT_DEG))  # trace(R_j R_kᵀ) below this: turned apart
    chosen: list[int] = []
    for k in order:
        turned = np.einsum("jik,ik->j", rotations[chosen], rotations[k]) < cos_min
        if (turned | (np.linalg.norm(centres[chosen] - centres[k], axis=1) > shift)).all():
            chosen.append(int(k))
            if len(chosen) == count:
                break
    return chosen


def _trimmed_means(d: np.ndarray, trim: float) -> np.ndarray:
    """``[K]``: the mean of each row's closest ``trim`` fraction of ``d`` ``[K, N]``."""
    return np.sort(d, axis=1)[:, : max(1, int(trim * d.shape[1]))].mean(axis=1)


def alignment_score(source: np.ndarray, target: np.ndarray, rotation: np.ndarray, translation: np.ndarray | None = None,
                    *, trim: float = defaults.TRIM, trees: tuple[NearestNeighbours, NearestNeighbours] | None = None,
                    normals: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """How far the clouds lie apart after ``target ≈ source @ rotation.T + translation`` (default: the
    translation that aligns the centroids): the mean nearest-neighbour distance, the average of
    source to target and target to source, each over its closest ``trim`` fraction (so partial overlap and outliers
    do not decide). ``trees``: :class:`~equivreg.cloud.NearestNeighbours` of ``source`` and ``target``, when already built.
    ``normals`` (of ``source`` and ``target``, each in its own frame): point-to-plane distances to the
    nearest neighbour's tangent plane instead, which drop the sampling floor of point distances —
    for refined poses, where what is left to tell apart is the surface, not the sampling (on
    ModelNet10 density pairs it kept fewer flips after ICP: 8 % against 12 %).

    Symmetric because one direction alone lets a sparse or partial cloud hide inside a wrong pose of
    the other (on ModelNet10 resampled pairs it chose fewer flipped poses: 10 % against 12 %).
    """
    trees = trees if trees is not None else (NearestNeighbours(source), NearestNeighbours(target))
    return float(_alignment_scores(source, target, np.asarray(rotation)[None], None if translation is None else np.asarray(translation)[None],
                                   trees, normals, trim)[0])


def _alignment_scores(source: np.ndarray, target: np.ndarray, rotations: np.ndarray, translations: np.ndarray | None,
                      trees: tuple[NearestNeighbours, NearestNeighbours], normals: tuple[np.ndarray, np.ndarray] | None,
                      trim: float = defaults.TRIM) -> np.ndarray:
    """:func:`alignment_score` of every pose ``[K, 3, 3]``, ``[K, 3]`` (``None``: centroids aligned) at once: ``[K]``
    (one query of all the moved points each way, not two a pose: verification's threads meet the GIL at every call)."""
    if translations is None:
        translations = target.mean(axis=0) - rotations @ source.mean(axis=0)
    k, tree_s, tree_t = len(rotations), *trees
    moved = source @ rotations.transpose(0, 2, 1) + translations[:, None]  # [K, N, 3] in the target's frame
    back = (target[None] - translations[:, None]) @ rotations  # [K, M, 3] in the source's frame
    forward, i_t = (a.reshape(k, -1) for a in tree_t.query(moved.reshape(-1, 3)))
    backward, i_s = (a.reshape(k, -1) for a in tree_s.query(back.reshape(-1, 3)))
    if normals is not None:
        n_s, n_t = normals
        forward = np.abs(((moved - target[i_t]) * n_t[i_t]).sum(axis=2))
        backward = np.abs(((back - source[i_s]) * n_s[i_s]).sum(axis=2))
    return 0.5 * (_trimmed_means(forward, trim) + _trimmed_means(backward, trim))


def select(source: np.ndarray, target: np.ndarray, candidates: Sequence[np.ndarray],
           translations: Sequence[np.ndarray] | None = None, *, max_points: int = defaults.SCORE_POINTS,
           normals: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[int, list[float]]:
    """Index of the candidate rotation (with its ``translations``; default: centroids aligned) with the
    lowest :func:`alignment_score`, and every score. Clouds larger than ``max_points`` are scored on
    every ``⌈N / max_points⌉``-th point (whole scans would cost seconds; fewer than ~1000 points
    chose worse on ModelNet10). ``normals``: see :func:`alignment_score`.

    >>> rng = np.random.default_rng(0); src = rng.normal(size=(200, 3)) * [3, 2, 1]
    >>> R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> select(src, src @ R.T, [np.eye(3), R])[0]
    1
    """
    if normals is not None:
        normals = (strided(normals[0], len(source), max_points), strided(normals[1], len(target), max_points))
    source, target = scored_points(source, max_points), scored_points(target, max_points)
    rotations = np.asarray(candidates, dtype=np.float64).reshape(-1, 3, 3)
    if translations is not None:
        if len(translations) != len(rotations):
            raise ValueError(f"{len(rotations)} candidates but {len(translations)} translations")
        translations = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    trees = (NearestNeighbours(source), NearestNeighbours(target))
    scores = _alignment_scores(source, target, rotations, translations, trees, normals).tolist()
    return int(np.argmin(scores)), scores


@dataclass(frozen=True)
class Verified:
    """The outcome of :func:`rank` (and ``verify``): the poses compared (polished; with ``verify``'s
    ``refine`` only the refined ones), the kept one and how unique it is."""

    rotations: np.ndarray  # [K, 3, 3]
    translations: np.ndarray  # [K, 3]
    scores: list[float]  # per pose: alignment_score (point-to-plane when polished; inf: not scored, rank's eligible)
    best: int  # the kept pose
    hypothesis: int  # the hypothesis it came from (in ``verify``: its rotations, then widen, then the proposals)
    #: ``(fit ratio, angle)`` of the best-fitting pose at least ``DISTINCT_DEG`` from the kept
    #: one: ratio = kept fit / its fit, in ``(0, 1]`` (up to ``1 / TIE_RATIO`` when point
    #: distances broke a tie); near 1 means another pose fits as well (a symmetric shape: the
    #: rotation is ambiguous). ``None`` when every pose agrees with the kept one. After ``verify``'s
    #: ``refine``, among the refined poses only. Where ``rank`` had ``prefer``: ``(fit ratio, angle,
    #: margin)`` of the distinct pose ``prefer`` scores highest, margin = the kept pose's score minus its
    #: (negative where the fit's pose was kept though ``prefer`` ranked this one higher, by less than
    #: ``prefer_by``; the fit ratio exceeds 1 where ``prefer`` kept a pose that fits worse).
    runner_up: tuple[float, ...] | None
    #: whether ``verify``'s ``widen`` rotations (and ``propose`` poses) were polished and ranked too (a poor fit).
    widened: bool = False
    #: how many poses ``verify``'s ``propose`` added (they follow ``rotations`` and ``widen``).
    proposed: int = 0
    #: ``[4, 4]``: the kept hypothesis as it started, before any refinement (``None`` from :func:`rank`).
    start: np.ndarray | None = None
    #: whether ``rank``'s ``prefer`` replaced the best fit's pose by the one it scores highest (``verify``'s judge).
    judged: bool = False


def rank(source: np.ndarray, target: np.ndarray, rotations: np.ndarray, translations: np.ndarray, *,
         normals: tuple[np.ndarray, np.ndarray] | None = None, max_points: int = defaults.SCORE_POINTS,
         support: np.ndarray | None = None, eligible: np.ndarray | None = None, prefer: np.ndarray | None = None,
         prefer_by: float = 0.0) -> Verified:
    """Score the poses ``[K, 3, 3]``, ``[K, 3]`` (:func:`select`; point-to-plane with ``normals``,
    point distances breaking ties within ``TIE_RATIO``), keep the best, find its runner-up.
    ``support`` ``[K]``: how many descriptor matches each pose explains; then only the poses within
    ``SUPPORT_TIE`` of the most supported compete, for the kept pose and for the runner-up (on partial
    scans a pose that slides along a wall can fit the overlap better than the truth, which explains
    a third as many matches). ``eligible`` ``[K]`` (booleans, at least one true): only those poses are
    scored and compete (the others' scores are ``inf``; e.g. the ones the polish pruned). ``prefer``
    ``[K]`` (higher is better; NaN counts as ``-inf``): the competing pose it scores highest is kept
    instead of the best fit's where it scores it more than ``prefer_by`` above that one (e.g. the learned
    judge's scores, :mod:`~equivreg.registration.judge`), and the runner-up is the distinct pose it
    scores highest (with the margin, :attr:`Verified.runner_up`)."""
    rotations, translations = np.asarray(rotations, dtype=np.float64), np.asarray(translations, dtype=np.float64)
    scored = np.arange(len(rotations)) if eligible is None else np.flatnonzero(eligible)
    _, some = select(source, target, list(rotations[scored]), list(translations[scored]), max_points=max_points, normals=normals)
    scores = np.full(len(rotations), np.inf)
    scores[scored] = some
    scores = scores.tolist()
    candidates = scored if support is None else scored[support[scored] >= (1.0 - defaults.SUPPORT_TIE) * np.max(support[scored])]
    best = min(candidates, key=scores.__getitem__)
    floor = defaults.FIT_FLOOR * float(np.sqrt(((target - target.mean(axis=0)) ** 2).sum(axis=1).mean()))
    tied = [int(k) for k in candidates if scores[k] * defaults.TIE_RATIO <= scores[best] + floor]
    if normals is not None and len(tied) > 1:  # surfaces cannot tell these apart; the samples may
        _, point_scores = select(source, target, list(rotations[tied]), list(translations[tied]), max_points=max_points)
        best = tied[int(np.argmin(point_scores))]
    replaced = False
    if prefer is not None:  # its choice, where it prefers it to the fit's by more than prefer_by
        prefer = np.where(np.isnan(prefer), -np.inf, prefer)
        top = max(candidates, key=prefer.__getitem__)
        replaced = bool(prefer[top] - prefer[best] > prefer_by)
        best = top if replaced else best
    angles = relative_angle_deg(rotations, rotations[best]).tolist()
    distinct = [k for k in candidates if angles[k] >= defaults.DISTINCT_DEG]
    runner: tuple[float, ...] | None = None
    if distinct and prefer is None:
        runner = max(((scores[best] + floor) / (scores[k] + floor), angles[k]) for k in distinct)
    elif distinct:  # the judge's runner-up, and how far it scored below the kept pose
        k = max(distinct, key=prefer.__getitem__)
        runner = ((scores[best] + floor) / (scores[k] + floor), angles[k], float(prefer[best] - prefer[k]))
    return Verified(rotations, translations, scores, int(best), int(best), runner, judged=replaced)
