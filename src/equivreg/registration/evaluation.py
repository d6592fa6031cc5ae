"""How well a transform aligns two clouds, in Open3D's terms: fitness and inlier RMSE."""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from ..cloud import point_spacing
from ..errors import InputError
from . import defaults

__all__ = ["Evaluation", "evaluate"]


class Evaluation(NamedTuple):
    """Result of :func:`evaluate`."""

    fitness: float  # inliers / source points, in [0, 1]
    inlier_rmse: float  # RMS distance of the inliers (0 when there are none)
    threshold: float  # the inlier distance used
    inliers: int


def evaluate(source: np.ndarray, target: np.ndarray, transformation: np.ndarray, threshold: float | None = None) -> Evaluation:
    """Score ``target ≈ T · source`` (``transformation`` ``[4, 4]``) as Open3D's ``evaluate_registration``:
    a source point is an inlier when its nearest target point lies within ``threshold`` (default:
    :data:`~equivreg.registration.defaults.INLIER_THRESHOLD` point spacings of the target).

    >>> P = np.random.default_rng(0).normal(size=(500, 3))
    >>> T = np.eye(4); T[:3, 3] = 10.0
    >>> e = evaluate(P, P + 10.0, T)
    >>> e.fitness == 1.0, e.inlier_rmse < 1e-12, evaluate(P, P + 10.0, np.eye(4)).fitness == 0.0
    (True, True, True)
    """
    source, target = np.asarray(source, dtype=np.float64), np.asarray(target, dtype=np.float64)
    T = np.asarray(transformation, dtype=np.float64)
    if source.ndim != 2 or source.shape[1] != 3 or target.ndim != 2 or target.shape[1] != 3:
        raise InputError(f"evaluate needs [N, 3] clouds, got {list(source.shape)} and {list(target.shape)}")
    if T.shape != (4, 4):
        raise InputError(f"transformation must be [4, 4], got {list(T.shape)}")
    if threshold is None:
        threshold = defaults.INLIER_THRESHOLD * point_spacing(target)
    dist, _ = cKDTree(target).query(source @ T[:3, :3].T + T[:3, 3], distance_upper_bound=threshold)
    inlier = np.isfinite(dist)
    count = int(inlier.sum())
    rmse = float(np.sqrt(np.mean(dist[inlier] ** 2))) if count else 0.0
    return Evaluation(count / max(1, len(source)), rmse, float(threshold), count)
