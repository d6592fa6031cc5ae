"""Subsampling clouds to a fixed count."""

from __future__ import annotations

import numpy as np

__all__ = ["farthest_point_sample", "random_sample"]


def farthest_point_sample(points: np.ndarray, n: int) -> np.ndarray:
    """``n`` points of ``[N, 3]`` by farthest-point sampling (Open3D), ``[n, 3]``.

    The first point is the one farthest from the centroid, so the selected *set* does not depend on
    the cloud's orientation or point order: rotated, permuted copies subsample to rotated copies.
    Clouds with at most ``n`` points are returned unchanged.
    """
    if len(points) <= n:
        return points
    import open3d as o3d

    start = int(np.argmax(((points - points.mean(axis=0)) ** 2).sum(axis=1)))
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    return np.asarray(cloud.farthest_point_down_sample(n, start_index=start).points)


def random_sample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points drawn without replacement (the paper's protocol for 7-Scenes); unchanged if ``N <= n``."""
    if len(points) <= n:
        return points
    return points[rng.choice(len(points), size=n, replace=False)]
