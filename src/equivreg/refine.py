"""Local refinement of a global estimate: point-to-plane ICP (Open3D) started from it."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["point_spacing", "estimate_normals", "icp", "refine_icp"]


def point_spacing(points: np.ndarray, sample: int = 2048, seed: int = 0) -> float:
    """Median distance from a point to its nearest other position ``d̄`` (on up to ``sample`` points):
    the scale that ICP thresholds and feature radii are set from, so they fit clouds of any size."""
    rng = np.random.default_rng(seed)
    sub = points if len(points) <= sample else points[rng.choice(len(points), sample, replace=False)]
    tree = cKDTree(points)
    d = tree.query(sub, k=min(2, len(points)))[0][:, -1]
    if (d == 0).any():  # duplicated points would make it 0 (and every normal a constant axis): look past them
        near = tree.query(sub, k=min(8, len(points)))[0]
        d = np.where(near > 0, near, np.inf).min(axis=1)
        d = d[np.isfinite(d)]
    return float(np.median(d)) if len(d) else 0.0


def _cloud(points: np.ndarray, spacing: float, normals: bool):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    if normals:
        pc.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=4.0 * spacing, max_nn=30))
    return pc


def estimate_normals(points: np.ndarray) -> np.ndarray:
    """Unit normals ``[N, 3]`` (Open3D, radius 4 d̄, up to 30 neighbours; unoriented) — the ones
    point-to-plane ICP uses."""
    return np.asarray(_cloud(points, point_spacing(points), True).normals)


def icp(
    source: np.ndarray,
    target: np.ndarray,
    init: np.ndarray | None = None,
    *,
    method: str = "point-to-plane",
    threshold: float | None = None,
    max_iterations: int = 50,
) -> np.ndarray:
    """ICP (Open3D) from ``init`` (4x4, default identity): the refined 4x4 transform, target ≈ T·source.

    ``init`` may be a stack ``[K, 4, 4]`` of starts: the clouds, the target's normals and the
    threshold are prepared once and each start is refined (the result is ``[K, 4, 4]``).
    ``threshold`` (the correspondence distance) defaults to 3 d̄ of the target (:func:`point_spacing`).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    d = point_spacing(target)
    thr = 3.0 * d if threshold is None else threshold
    est = reg.TransformationEstimationPointToPlane() if method == "point-to-plane" else reg.TransformationEstimationPointToPoint()
    src, tgt = _cloud(source, d, False), _cloud(target, d, method == "point-to-plane")
    starts = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    out = [
        np.asarray(reg.registration_icp(src, tgt, thr, T0, est, reg.ICPConvergenceCriteria(max_iteration=max_iterations)).transformation)
        for T0 in starts.reshape(-1, 4, 4)
    ]
    return np.stack(out).reshape(starts.shape)


def refine_icp(source: np.ndarray, target: np.ndarray, transform: np.ndarray) -> np.ndarray:
    """Point-to-plane ICP started from a global estimate ``transform`` (4x4, or a stack ``[K, 4, 4]``)."""
    return icp(source, target, transform, method="point-to-plane")
