"""The verification stage: refine every hypothesis locally, rank them, and widen the net on a poor fit."""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable

import numpy as np

from ..cloud import estimate_normals, point_spacing
from . import defaults
from .correspondence import Proposal
from .judge import Judge, PairGeometry, pose_features
from .refine import Refiner, _polish, poses
from .scoring import Verified, distinct_poses, rank, scored_points, select, strided

__all__ = ["verify", "Proposer"]


#: More poses from the two scored clouds and their normals, as a :class:`~equivreg.registration.Proposal`
#: (e.g. :func:`~equivreg.registration.descriptor_proposal`).
Proposer = Callable[[np.ndarray, np.ndarray, tuple[np.ndarray, np.ndarray]], Proposal]


def verify(source: np.ndarray, target: np.ndarray, rotations: np.ndarray, *, steps: int = defaults.POLISH_STEPS,
           max_points: int = defaults.SCORE_POINTS, refine: Refiner | None = None, widen: np.ndarray | None = None,
           propose: Proposer | None = None, normals: tuple[np.ndarray | None, np.ndarray | None] | None = None,
           refined_poses: int = defaults.ICP_POSES, judge: Judge | None = None) -> Verified:
    """Check the hypotheses ``rotations`` ``[K, 3, 3]`` (centroids aligned) on two clouds and keep the best.

    With ``steps > 0`` every hypothesis is first refined by :func:`~equivreg.registration.refine.polish`
    and scored by point-to-plane distances, point distances breaking ties (``TIE_RATIO``) — without
    ``refine`` or a proposal's support only the poses the polish did not prune (``PRUNE_RATIO`` after
    ``PRUNE_AFTER`` steps, by trimmed point distances; the others score ``inf``); with
    ``steps=0`` the hypotheses are scored as they are, by point distances. ``widen`` (with ``steps > 0``;
    e.g. :func:`~equivreg.registration.hypotheses.search_rotations`): more rotations ``[M, 3, 3]``, and
    ``propose``: more full poses from the clouds (e.g. FPFH matches), both polished and ranked with the
    rest only when even the kept fit exceeds ``SEARCH_FIT`` of the target's point spacings (every
    hypothesis missed, as on a partial scan); :attr:`Verified.widened` says whether they were, and
    :attr:`Verified.hypothesis` counts them after ``rotations`` (``widen``, then the proposals). A
    :class:`~equivreg.registration.Proposal` with a ``support`` then lets only the best-supported
    polished (and refined) poses compete on fit (:func:`~equivreg.registration.rank`); one marked
    ``capped`` has its poses polished within ``MATCH_CAP`` from the first step (they start on the overlap).
    ``refine`` (with ``steps > 0``; e.g. ICP on the whole clouds) refines the kept and the next best
    distinct polished poses (``refined_poses`` in all) further, and the best of those is kept — its
    runner-up judged among them too (on a 3DMatch pair the polished pose fitted
    the 1024 scored points better at 7.4° off than ICP's on all 19k at 1.5°). Clouds larger
    than ``max_points`` are used at every ``⌈N / max_points⌉``-th point. ``normals``: of each cloud,
    ``[N, 3]`` unit vectors where the input had them (``None``: estimated). ``judge``: once widened
    (and unless the proposals have a ``support``, which then judges: dense scans), every pose is
    polished to the end (none pruned) — without ``refine``, those fitting within ``JUDGED_RATIO`` of the
    best then ``JUDGED_STEPS`` steps further, and only they compete — and the one it
    scores highest among those competing is kept
    where it scores it more than ``JUDGE_OVERRIDE`` above the best fit's
    (:class:`~equivreg.registration.judge.Judge`: on partial pairs the best fit is often a wrong flip
    that overlaps more); with ``refine`` it chooses again among the refined poses.

    >>> rng = np.random.default_rng(0); src = rng.normal(size=(300, 3)) * [3, 2, 1]
    >>> R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> v = verify(src, src @ R.T + 1.0, np.stack([np.eye(3), R]))
    >>> v.best, bool(np.allclose(v.rotations[v.best], R)), bool(np.allclose(v.translations[v.best], 1.0))
    (1, True, True)
    >>> d = rng.normal(size=(1000, 3)); egg = d / np.linalg.norm(d, axis=1, keepdims=True) * [3, 2, 1]
    >>> egg[:, 0] *= np.where(egg[:, 0] > 0, 2.0, 1.0)  # no symmetry maps x to −x
    >>> F = np.diag([-1.0, -1.0, 1.0])  # 180° about z
    >>> v = verify(egg, egg @ F.T, np.eye(3)[None], widen=np.stack([np.eye(3), F]))  # I misses: widened
    >>> v.widened, v.hypothesis, bool(np.allclose(v.rotations[v.best], F))  # the second of widen (index 1 + 1)
    (True, 2, True)
    >>> verify(egg, egg @ F.T, F[None], widen=np.stack([np.eye(3), F])).widened  # F fits: widen is not needed
    False
    """
    rotations = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    src, tgt = scored_points(source, max_points), scored_points(target, max_points)
    if steps <= 0:
        if refine is not None or widen is not None or propose is not None:
            raise ValueError("refine, widen and propose need polished poses (steps > 0)")
        translations = target.mean(axis=0) - np.einsum("kij,j->ki", rotations, source.mean(axis=0))
        ranked = rank(src, tgt, rotations, translations, max_points=max_points)
        return dataclasses.replace(ranked, start=poses(rotations[ranked.best : ranked.best + 1], translations[ranked.best : ranked.best + 1])[0])
    spacing = point_spacing(tgt)
    scored_normals = tuple(estimate_normals(pts, d) if n is None else strided(n, len(full), max_points)
                           for pts, n, full, d in zip((src, tgt), normals or (None, None), (source, target), (None, spacing)))

    def aligned(rots: np.ndarray) -> np.ndarray:  # [k, 4, 4]: each rotation with the scored centroids aligned
        return poses(rots, tgt.mean(axis=0) - np.einsum("kij,j->ki", rots, src.mean(axis=0)))

    def ranking(R: np.ndarray, t: np.ndarray, refined: np.ndarray | None) -> Verified:
        """Once widened, with the proposal's support (among every pose: the best supported may have
        been pruned). Else, without ``refine``, among the poses polished to the end (``refined``; the
        pruned ones cannot win: 4 of 15 poses are left on noisy ModelNet40 pairs); with it, every
        pose is scored, as ``refine`` takes the best distinct ones in the order of their scores. The
        judge weighs in where :func:`judging`."""
        eligible = refined if refine is None and support is None else None
        prefer = _judge_scores(judge, geometry(), R, t, eligible) if judging() else None
        if support is not None:
            return rank(src, tgt, R, t, normals=scored_normals, max_points=max_points, support=support(poses(R, t)))
        return rank(src, tgt, R, t, normals=scored_normals, max_points=max_points, eligible=eligible, prefer=prefer,
                    prefer_by=defaults.JUDGE_OVERRIDE)

    def judging() -> bool:  # a poor fit, and no proposals' support to judge by (dense scans)
        return judge is not None and widened and support is None

    @functools.cache
    def geometry() -> PairGeometry:
        return PairGeometry.of(src, tgt, *scored_normals, spacing)

    starts, support, widened = aligned(rotations), None, False
    R, t, refined = _polish(src, tgt, starts[:, :3, :3], translations=starts[:, :3, 3], target_normals=scored_normals[1],
                            steps=steps, spacing=spacing)
    ranked = ranking(R, t, refined)
    widened = (widen is not None or propose is not None) and ranked.scores[ranked.best] > defaults.SEARCH_FIT * spacing
    proposed = 0
    if widened:  # a poor fit: the extra hypotheses too, ranked with the poses already polished
        turns = np.zeros((0, 3, 3)) if widen is None else np.asarray(widen, dtype=np.float64).reshape(-1, 3, 3)
        found = propose(src, tgt, scored_normals) if propose is not None else Proposal(np.zeros((0, 4, 4)))
        proposed, support = len(found.poses), found.support
        extra = np.concatenate([aligned(turns), np.asarray(found.poses, dtype=np.float64).reshape(-1, 4, 4)])
        capped = np.r_[np.zeros(len(turns), dtype=bool), np.full(proposed, found.capped)]
        if judging() and not refined.all():  # the judge compares every pose polished to the end
            R[~refined], t[~refined], _ = _polish(src, tgt, starts[~refined, :3, :3], translations=starts[~refined, :3, 3],
                                                  target_normals=scored_normals[1], steps=steps, spacing=spacing, prune=False)
            refined[:] = True
        if len(extra):
            R2, t2, refined2 = _polish(src, tgt, extra[:, :3, :3], translations=extra[:, :3, 3], target_normals=scored_normals[1],
                                       steps=steps, spacing=spacing, capped=capped, prune=not judging())
            starts, R, t, refined = np.r_[starts, extra], np.r_[R, R2], np.r_[t, t2], np.r_[refined, refined2]
        if judging() and refine is None:  # the judge compares the best fits polished further (with refine, ICP does)
            fits = np.asarray(select(src, tgt, list(R), list(t), max_points=max_points, normals=scored_normals)[1])
            refined = fits <= defaults.JUDGED_RATIO * fits.min()
            R[refined], t[refined], _ = _polish(src, tgt, R[refined], translations=t[refined], target_normals=scored_normals[1],
                                                steps=defaults.JUDGED_STEPS, spacing=spacing, prune=False, first_step=steps)
        if len(extra) or judging():
            ranked = ranking(R, t, refined)
    origin = np.arange(len(R))
    if refine is not None:
        top = _best_distinct(ranked, src.mean(axis=0), refined_poses, defaults.ICP_THRESHOLD * spacing)
        after = refine(poses(R[top], t[top]))  # on denser clouds: judged among themselves, not against
        R, t, origin = after[:, :3, :3], after[:, :3, 3], top  # poses that fit only the scored subsample better
        ranked = ranking(R, t, None)
    kept = int(origin[ranked.best])
    return dataclasses.replace(ranked, hypothesis=kept, widened=widened, proposed=proposed, start=starts[kept])


def _judge_scores(judge: Judge, pair: PairGeometry, R: np.ndarray, t: np.ndarray, eligible: np.ndarray | None) -> np.ndarray:
    """``[K]``: the judge's score of each pose ``R``, ``t`` that competes (``eligible``; all where ``None``), ``-inf`` elsewhere."""
    scored = np.ones(len(R), dtype=bool) if eligible is None else eligible
    scores = np.full(len(R), -np.inf)
    scores[scored] = judge.scores(pose_features(pair, R[scored], t[scored]))
    return scores


def _best_distinct(ranked: Verified, centre: np.ndarray, count: int, shift: float) -> np.ndarray:
    """Indices of up to ``count`` distinct poses (:func:`~equivreg.registration.scoring.distinct_poses`), the
    kept one first, then by score; distinct by where they move the source's ``centre`` (not by their
    translations, which depend on where the origin lies)."""
    moved = np.einsum("kij,j->ki", ranked.rotations, centre) + ranked.translations  # [K, 3]
    order = [ranked.best] + [int(k) for k in np.argsort(ranked.scores, kind="stable") if k != ranked.best]
    return np.array(distinct_poses(ranked.rotations, moved, order, count, shift), dtype=int)
