"""Hypotheses from local descriptors: FPFH matches and a RANSAC over them, for partial overlap.

The principal frames and the centroids move when part of a shape or scene is missing; a match of
local surface descriptors does not. :func:`descriptor_poses` proposes full poses (rotation *and*
translation) from FPFH correspondences (Rusu et al. 2009, through Open3D) by a seeded, batched
RANSAC: three matches per trial, Kabsch, the trials with the most matches within
``RANSAC_INLIER`` point spacings kept as distinct poses, each refitted to its inliers. They are not
the answer: ``verify`` polishes and ranks them with the other families.

The draws are by index with a fixed seed and FPFH is nearly rotation-invariant, so the poses rotate
with the clouds — not exactly: Open3D orients estimated normals by the coordinate axes, and a
flipped normal changes a descriptor (on crops turned by 90° the best pose moved by ~5°). The
polish that follows does not depend on that.
"""

from __future__ import annotations

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..cloud import open3d_cloud, point_spacing
from ..geometry import kabsch
from . import defaults
from .scoring import distinct_poses

__all__ = ["fpfh", "descriptor_poses"]


def fpfh(points: np.ndarray, spacing: float, normals: np.ndarray | None = None) -> np.ndarray:
    """FPFH descriptors ``[N, 33]`` within ``FPFH_RADIUS`` point spacings (Open3D); ``normals``
    ``[N, 3]`` when known (else estimated within :data:`~equivreg.cloud.NORMAL_RADIUS` spacings)."""
    import open3d as o3d

    pc = open3d_cloud(points, spacing, normals=normals is None)
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.ascontiguousarray(normals, dtype=np.float64))
    search = o3d.geometry.KDTreeSearchParamHybrid(radius=defaults.FPFH_RADIUS * spacing, max_nn=defaults.FPFH_NEIGHBOURS)
    return np.asarray(o3d.pipelines.registration.compute_fpfh_feature(pc, search).data).T


def _matches(f_source: np.ndarray, f_target: np.ndarray) -> np.ndarray:
    """``[C, 2]`` index pairs: each point's nearest descriptor in the other cloud, both ways."""
    to_target = cKDTree(f_target).query(f_source)[1]
    to_source = cKDTree(f_source).query(f_target)[1]
    return np.unique(np.r_[np.c_[np.arange(len(f_source)), to_target], np.c_[to_source, np.arange(len(f_target))]], axis=0)


def descriptor_poses(source: np.ndarray, target: np.ndarray, *, normals: tuple[np.ndarray | None, np.ndarray | None] = (None, None),
                     count: int = defaults.DESCRIPTOR_POSES, trials: int = defaults.RANSAC_TRIALS, seed: int = 0) -> np.ndarray:
    """Up to ``count`` distinct poses ``[K, 4, 4]`` (``target ≈ T·source``), best supported first, from
    FPFH matches of ``source`` ``[N, 3]`` and ``target`` ``[M, 3]`` (``normals``: of each, where known).

    >>> rng = np.random.default_rng(0); P = rng.normal(size=(800, 3)) * [3.0, 2.0, 1.0]
    >>> from scipy.spatial.transform import Rotation
    >>> R = Rotation.from_rotvec([0.5, -2.0, 1.0]).as_matrix()
    >>> T = descriptor_poses(P, P @ R.T + 1.0)
    >>> T.shape[1:], bool(np.abs(T[0, :3, :3] - R).max() < 0.05), bool(np.abs(T[0, :3, 3] - 1.0).max() < 0.05)  # near: to be polished
    ((4, 4), True, True)
    """
    spacing = point_spacing(target) if min(len(source), len(target)) >= 3 else 0.0  # three matches fix a pose
    if spacing <= 0:
        return np.zeros((0, 4, 4))
    matches = _matches(fpfh(source, spacing, normals[0]), fpfh(target, spacing, normals[1]))
    if len(matches) < 3:
        return np.zeros((0, 4, 4))
    c_s, c_t = source.mean(axis=0), target.mean(axis=0)  # centred: the squared distances below cancel less
    p, q = torch.from_numpy(source[matches[:, 0]] - c_s), torch.from_numpy(target[matches[:, 1]] - c_t)  # [C, 3]
    # three matches per trial (a repeated one makes a degenerate trial, which nothing supports)
    picks = torch.from_numpy(np.random.default_rng(seed).integers(0, len(matches), size=(trials, 3)))
    fits = kabsch(p[picks], q[picks])  # per trial: [T, 3, 3], [T, 3]
    # ‖R p + t − q‖² = ‖p‖² + ‖q‖² + ‖t‖² + 2 (Rᵀt)·p − 2 t·q − 2 vec(R)·vec(q pᵀ): one matrix product for all trials
    per_match = torch.cat([p, q, (q[:, :, None] * p[:, None, :]).reshape(-1, 9)], dim=1)  # [C, 15]
    per_trial = torch.cat([2 * torch.einsum("tji,tj->ti", fits.rotation, fits.translation), -2 * fits.translation,
                           -2 * fits.rotation.reshape(-1, 9)], dim=1)  # [T, 15]
    square = per_trial @ per_match.T  # [T, C], completed in place (4000 x C doubles: 65 MB at 1024 points)
    square += (p * p).sum(1) + (q * q).sum(1)
    square += (fits.translation ** 2).sum(1, keepdim=True)
    inliers = square <= (defaults.RANSAC_INLIER * spacing) ** 2
    support = inliers.sum(dim=1)
    # best supported first; centred, a trial's translation is where it moves the source's centroid
    order = [k for k in torch.argsort(support, descending=True, stable=True).tolist() if support[k] >= 3]
    chosen = distinct_poses(fits.rotation.numpy(), fits.translation.numpy(), order, count, defaults.RANSAC_INLIER * spacing)
    refits = [kabsch(p[inliers[k]], q[inliers[k]]) for k in chosen]  # each trial refitted to the matches it explains
    T = torch.eye(4, dtype=torch.float64).repeat(len(chosen), 1, 1)
    for T_k, fit in zip(T, refits):
        T_k[:3, :3] = fit.rotation
        T_k[:3, 3] = fit.translation + torch.from_numpy(c_t) - fit.rotation @ torch.from_numpy(c_s)
    return T.numpy()
