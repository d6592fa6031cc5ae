"""Subsampling clouds to a fixed count."""

from __future__ import annotations

import numpy as np

__all__ = ["CANONICAL_RMS_RADIUS", "normalize_cloud", "farthest_point_sample", "random_sample", "evenly_spaced"]

#: Clouds enter the encoder centred and scaled to this RMS distance from their centroid, in training
#: and at inference alike.
CANONICAL_RMS_RADIUS = 0.5


def normalize_cloud(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre a cloud ``[N, 3]`` on its centroid and scale it to RMS radius 0.5: ``(normalised, centroid, scale)``.

    >>> p, c, s = normalize_cloud(np.array([[0.0, 0, 0], [2, 0, 0]]))
    >>> p.tolist(), c.tolist(), s
    ([[-0.5, 0.0, 0.0], [0.5, 0.0, 0.0]], [1.0, 0.0, 0.0], 2.0)
    """
    centroid = points.mean(axis=0)
    centred = points - centroid
    scale = float(np.sqrt((centred**2).sum(axis=1).mean())) / CANONICAL_RMS_RADIUS
    return centred / scale, centroid, scale


def _argmax_lexicographic(keys: list[np.ndarray], rtol: float) -> int:
    """Index maximising ``keys[0]``, ties (within ``rtol``) broken by ``keys[1]``, then ``keys[2]``..."""
    cand = None
    for key in keys:
        k = key if cand is None else np.where(cand, key, -np.inf)
        top = k.max()
        within = k >= top - rtol * abs(top)
        cand = within if cand is None else cand & within
        if np.count_nonzero(cand) == 1:
            break
    return int(np.flatnonzero(cand)[0])


def farthest_point_sample(points: np.ndarray, n: int, *, rtol: float = 1e-9) -> np.ndarray:
    """``n`` of the ``[N, 3]`` points by farthest-point sampling, ``[n, 3]`` (unchanged if ``N <= n``).

    The selection is independent of the cloud's orientation and point order, so rotated, permuted
    copies subsample to rotated copies of one subset. Plain FPS (e.g. Open3D's) breaks ties by point
    index, and quantised real data (ModelNet's 6-decimal files) is full of exact ties: here a choice
    within ``rtol`` of the best is a tie, broken by rotation-invariant keys (the Mahalanobis then the
    Euclidean distance to the centroid). Only exact symmetries of the cloud remain ambiguous.

    >>> P = np.random.default_rng(0).normal(size=(500, 3))
    >>> R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> a, b = farthest_point_sample(P, 64), farthest_point_sample(P[::-1] @ R.T, 64)
    >>> bool(np.allclose(np.sort(a @ R.T, axis=0), np.sort(b, axis=0)))
    True
    """
    if len(points) <= n:
        return points
    centred = points - points.mean(axis=0)
    r2 = (centred**2).sum(axis=1)  # [N]
    maha = ((centred @ np.linalg.pinv(centred.T @ centred / len(points))) * centred).sum(axis=1)  # [N]
    first = _argmax_lexicographic([r2, maha], rtol)
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = first
    d2 = ((centred - centred[first]) ** 2).sum(axis=1)  # squared distance to the chosen set
    for i in range(1, n):
        nxt = int(d2.argmax())
        top = d2[nxt]
        if np.count_nonzero(d2 >= top - rtol * top) > 1:  # a tie: decide by the invariant keys
            nxt = _argmax_lexicographic([d2, maha, r2], rtol)
        chosen[i] = nxt
        # |x - c|² = |x|² - 2 x·c + |c|²: one mat-vec instead of an [N, 3] temporary
        np.minimum(d2, r2 - 2.0 * (centred @ centred[nxt]) + r2[nxt], out=d2)
    return points[chosen]


def random_sample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points drawn without replacement (the paper's protocol for 7-Scenes); unchanged if ``N <= n``."""
    if len(points) <= n:
        return points
    return points[rng.choice(len(points), size=n, replace=False)]


def evenly_spaced(n: int, k: int | None) -> list[int]:
    """``k`` indices evenly spread over ``range(n)`` (all of them if ``k`` is None or ≥ n): sources
    list shapes by class, so a prefix would be one class.

    >>> evenly_spaced(10, 3)
    [0, 4, 9]
    """
    if k is None or k >= n:
        return list(range(n))
    return [int(i) for i in np.linspace(0, n - 1, k).round()]
