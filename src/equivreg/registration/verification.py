"""The verification stage: refine every hypothesis locally, rank them, and widen the net on a poor fit."""

from __future__ import annotations

import dataclasses

import numpy as np

from ..cloud import estimate_normals, point_spacing
from . import defaults
from .refine import Refiner, polish, poses
from .scoring import Verified, rank, scored_points, strided

__all__ = ["verify"]


def verify(source: np.ndarray, target: np.ndarray, rotations: np.ndarray, *, steps: int = defaults.POLISH_STEPS,
           max_points: int = defaults.SCORE_POINTS, refine: Refiner | None = None, widen: np.ndarray | None = None,
           normals: tuple[np.ndarray | None, np.ndarray | None] | None = None) -> Verified:
    """Check the hypotheses ``rotations`` ``[K, 3, 3]`` (centroids aligned) on two clouds and keep the best.

    With ``steps > 0`` every hypothesis is first refined by :func:`~equivreg.registration.refine.polish`
    and scored by point-to-plane distances, point distances breaking ties (``TIE_RATIO``); with
    ``steps=0`` the hypotheses are scored as they are, by point distances. ``refine`` (with ``steps > 0``;
    e.g. ICP on every point) refines the polished poses further, and the polished and refined poses
    are ranked together, so it cannot make the kept fit worse. ``widen`` (with ``steps > 0``; e.g.
    :func:`~equivreg.registration.hypotheses.search_rotations`): more rotations ``[M, 3, 3]``, polished
    (and refined) and ranked with the rest only when even the kept fit exceeds ``SEARCH_FIT`` of the
    target's point spacings (every hypothesis missed, as on a partial scan); :attr:`Verified.widened`
    says whether they were, and :attr:`Verified.hypothesis` counts them after ``rotations``. Clouds
    larger than ``max_points`` are used at every ``⌈N / max_points⌉``-th point. ``normals``: of each
    cloud, ``[N, 3]`` unit vectors where the input had them (``None``: estimated).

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
        if refine is not None or widen is not None:
            raise ValueError("refine and widen need polished poses (steps > 0)")
        translations = target.mean(axis=0) - np.einsum("kij,j->ki", rotations, source.mean(axis=0))
        return rank(src, tgt, rotations, translations, max_points=max_points)
    scored_normals = tuple(estimate_normals(pts) if n is None else strided(n, len(full), max_points)
                           for pts, n, full in zip((src, tgt), normals or (None, None), (source, target)))

    def prepared(rots: np.ndarray, first: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The polished (and refined) poses of ``rots`` ``[k, 3, 3]``, ``[k, 3]``, and the input each came from."""
        R, t = polish(src, tgt, rots, target_normals=scored_normals[1], steps=steps)
        origin = first + np.arange(len(rots))
        if refine is not None:
            refined = refine(poses(R, t))
            R, t, origin = np.r_[R, refined[:, :3, :3]], np.r_[t, refined[:, :3, 3]], np.r_[origin, origin]
        return R, t, origin

    R, t, origin = prepared(rotations, 0)
    ranked = rank(src, tgt, R, t, normals=scored_normals, max_points=max_points)
    widened = widen is not None and len(widen) > 0 and ranked.scores[ranked.best] > defaults.SEARCH_FIT * point_spacing(tgt)
    if widened:  # a poor fit: the extra rotations too, ranked with the poses already polished
        R2, t2, origin2 = prepared(np.asarray(widen, dtype=np.float64).reshape(-1, 3, 3), len(rotations))
        R, t, origin = np.r_[R, R2], np.r_[t, t2], np.r_[origin, origin2]
        ranked = rank(src, tgt, R, t, normals=scored_normals, max_points=max_points)
    return dataclasses.replace(ranked, hypothesis=int(origin[ranked.best]), widened=widened)
