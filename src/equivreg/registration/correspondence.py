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

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..cloud import estimate_normals, point_spacing
from ..geometry import kabsch
from . import defaults
from .scoring import distinct_poses

__all__ = ["fpfh", "Describer", "descriptor_matches", "descriptor_poses", "descriptor_proposal", "Matches", "Proposal"]


def fpfh(points: np.ndarray, spacing: float, normals: np.ndarray | None = None) -> np.ndarray:
    """FPFH descriptors ``[N, 33]`` within ``FPFH_RADIUS`` point spacings (Open3D's tensor API: the
    legacy one's values to the bit, in 0.57× its time); ``normals`` ``[N, 3]`` when known (else
    :func:`~equivreg.cloud.estimate_normals`)."""
    import open3d as o3d

    pts = np.ascontiguousarray(points, dtype=np.float64)
    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts))
    known = estimate_normals(pts, spacing) if normals is None else normals
    pc.point.normals = o3d.core.Tensor(np.ascontiguousarray(known, dtype=np.float64))
    feature = o3d.t.pipelines.registration.compute_fpfh_feature(pc, max_nn=defaults.FPFH_NEIGHBOURS, radius=defaults.FPFH_RADIUS * spacing)
    return feature.numpy()


def _matches(f_source: np.ndarray, f_target: np.ndarray) -> np.ndarray:
    """``[C, 2]`` index pairs: each point's nearest descriptor in the other cloud, both ways (queried on
    torch's thread count: the same answers, 1.8× faster on two cores for one pair alone)."""
    workers = torch.get_num_threads()
    to_target = cKDTree(f_target).query(f_source, workers=workers)[1]
    to_source = cKDTree(f_source).query(f_target, workers=workers)[1]
    return np.unique(np.r_[np.c_[np.arange(len(f_source)), to_target], np.c_[to_source, np.arange(len(f_target))]], axis=0)


#: Trial × match residuals computed at once (elements): 2 MB of doubles, so that the passes over a
#: block stay in cache (4000 trials × 7259 matches of a 3DMatch pair on one thread: 0.62 s at 64 MB
#: blocks, 0.10 s at these; the same counts).
_BLOCK = 1 << 18
#: Triples of matches drawn at once by :meth:`Matches.poses`.
_DRAW_BLOCK = 1 << 16


def _squared_residuals(p: torch.Tensor, q: torch.Tensor, rotation: torch.Tensor, translation: torch.Tensor) -> Iterator[torch.Tensor]:
    """``‖R p + t − q‖²`` ``[T', C]`` of every trial's pose ``[T, 3, 3]``, ``[T, 3]`` and every match ``p, q``
    ``[C, 3]``, in blocks of trials: ``‖p‖² + ‖q‖² + ‖t‖² + 2 (Rᵀt)·p − 2 t·q − 2 vec(R)·vec(q pᵀ)``, one
    matrix product per block."""
    per_match = torch.cat([p, q, (q[:, :, None] * p[:, None, :]).reshape(-1, 9)], dim=1)  # [C, 15]
    per_trial = torch.cat([2 * torch.einsum("tji,tj->ti", rotation, translation), -2 * translation,
                           -2 * rotation.reshape(-1, 9)], dim=1)  # [T, 15]
    lengths, shifts = (p * p).sum(1) + (q * q).sum(1), (translation**2).sum(1, keepdim=True)
    rows = max(1, _BLOCK // len(p))
    for start in range(0, len(per_trial), rows):
        square = per_trial[start : start + rows] @ per_match.T  # completed in place
        square += lengths
        square += shifts[start : start + rows]
        yield square


@dataclass(frozen=True)
class Matches:
    """FPFH matches of two clouds (:func:`descriptor_matches`): the matched points, centred on each
    cloud's centroid, and the distance within which a pose explains a match."""

    source: torch.Tensor  # [C, 3], source points minus the source centroid
    target: torch.Tensor  # [C, 3], their matches minus the target centroid
    source_centre: np.ndarray  # [3]
    target_centre: np.ndarray  # [3]
    radius: float  # RANSAC_INLIER target point spacings

    def support(self, transforms: np.ndarray) -> np.ndarray:
        """How many matches each pose ``[K, 4, 4]`` (``target ≈ T·source``) explains: ``[K]`` counts."""
        T = torch.from_numpy(np.asarray(transforms, dtype=np.float64).reshape(-1, 4, 4))
        R = T[:, :3, :3]  # in centred coordinates the translation is t + R c_s − c_t
        t = T[:, :3, 3] + R @ torch.from_numpy(self.source_centre) - torch.from_numpy(self.target_centre)
        return torch.cat([(block <= self.radius**2).sum(dim=1) for block in _squared_residuals(self.source, self.target, R, t)]).numpy()

    def _consistent_triples(self, trials: int, seed: int) -> torch.Tensor:
        """Up to ``trials`` seeded draws ``[T, 3]`` of three matches whose source and target triangles
        have sides within ``EDGE_SIMILARITY`` of each other (Open3D's edge-length checker), from at most
        ``RANSAC_DRAWS`` draws: a rigid pose keeps every length, so the others cannot be right. (A
        repeated match makes a degenerate triple, which nothing supports.)"""
        rng, kept, found = np.random.default_rng(seed), [], 0
        both = torch.cat([self.source, self.target], dim=1).numpy()  # [C, 6]: one gather a side for both clouds
        for start in range(0, defaults.RANSAC_DRAWS, _DRAW_BLOCK):
            picks = rng.integers(0, len(both), size=(min(_DRAW_BLOCK, defaults.RANSAC_DRAWS - start), 3))
            for i, j in ((0, 1), (1, 2), (2, 0)):  # side by side, on the draws that passed the sides before
                d = np.take(both, picks[:, i], axis=0)
                d -= np.take(both, picks[:, j], axis=0)
                d *= d
                s, t = d[:, 0] + d[:, 1] + d[:, 2], d[:, 3] + d[:, 4] + d[:, 5]  # the squared side in each cloud
                picks = picks[np.minimum(s, t) >= defaults.EDGE_SIMILARITY**2 * np.maximum(s, t)]
            kept.append(torch.from_numpy(picks[: trials - found]))
            found += len(kept[-1])
            if found == trials:
                break
        return torch.cat(kept)

    def poses(self, *, count: int = defaults.DESCRIPTOR_POSES, trials: int = defaults.RANSAC_TRIALS, seed: int = 0) -> np.ndarray:
        """Up to ``count`` distinct poses ``[K, 4, 4]``, best supported first, by a seeded RANSAC of
        ``trials`` draws of three matches, each refitted to the matches it explains."""
        p, q, radius_sq = self.source, self.target, self.radius**2
        if len(p) < 3:
            return np.zeros((0, 4, 4))
        picks = self._consistent_triples(trials, seed)
        fits = kabsch(p[picks], q[picks])  # per trial: [T, 3, 3], [T, 3]
        support = torch.cat([(block <= radius_sq).sum(dim=1) for block in _squared_residuals(p, q, fits.rotation, fits.translation)])
        # best supported first; centred, a trial's translation is where it moves the source's centroid
        order = [k for k in torch.argsort(support, descending=True, stable=True).tolist() if support[k] >= 3]
        chosen = distinct_poses(fits.rotation.numpy(), fits.translation.numpy(), order, count, self.radius)
        if not chosen:
            return np.zeros((0, 4, 4))
        inliers = torch.cat(list(_squared_residuals(p, q, fits.rotation[chosen], fits.translation[chosen]))) <= radius_sq
        refits = [kabsch(p[mask], q[mask]) for mask in inliers]  # each trial refitted to the matches it explains
        T = torch.eye(4, dtype=torch.float64).repeat(len(chosen), 1, 1)
        c_s, c_t = torch.from_numpy(self.source_centre), torch.from_numpy(self.target_centre)
        for T_k, fit in zip(T, refits):
            T_k[:3, :3] = fit.rotation
            T_k[:3, 3] = fit.translation + c_t - fit.rotation @ c_s
        return T.numpy()


#: Descriptors ``([N, D], [M, D])`` of two clouds ``[N, 3]``, ``[M, 3]`` (e.g. a model's learned ones).
Describer = Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]]


def descriptor_matches(source: np.ndarray, target: np.ndarray, *,
                       normals: tuple[np.ndarray | None, np.ndarray | None] = (None, None), describe: Describer | None = None) -> Matches:
    """The descriptor matches of ``source`` ``[N, 3]`` and ``target`` ``[M, 3]``: FPFH (``normals``: of
    each, where known) or ``describe``'s, and the inlier distance scaled by the target's point spacing."""
    spacing = point_spacing(target) if min(len(source), len(target)) >= 3 else 0.0  # three matches fix a pose
    c_s, c_t = source.mean(axis=0), target.mean(axis=0)  # centred: the squared distances cancel less
    if spacing <= 0:
        return Matches(torch.zeros(0, 3, dtype=torch.float64), torch.zeros(0, 3, dtype=torch.float64), c_s, c_t, 0.0)
    described = describe(source, target) if describe is not None else (fpfh(source, spacing, normals[0]), fpfh(target, spacing, normals[1]))
    matches = _matches(*described)
    return Matches(torch.from_numpy(source[matches[:, 0]] - c_s), torch.from_numpy(target[matches[:, 1]] - c_t), c_s, c_t,
                   defaults.RANSAC_INLIER * spacing)


def descriptor_poses(source: np.ndarray, target: np.ndarray, *, normals: tuple[np.ndarray | None, np.ndarray | None] = (None, None),
                     count: int = defaults.DESCRIPTOR_POSES, trials: int = defaults.RANSAC_TRIALS, seed: int = 0,
                     describe: Describer | None = None) -> np.ndarray:
    """Up to ``count`` distinct poses ``[K, 4, 4]`` (``target ≈ T·source``), best supported first, from
    FPFH (or ``describe``'s) matches of ``source`` ``[N, 3]`` and ``target`` ``[M, 3]`` (``normals``: of each, where known).

    >>> rng = np.random.default_rng(0); P = rng.normal(size=(800, 3)) * [3.0, 2.0, 1.0]
    >>> from scipy.spatial.transform import Rotation
    >>> R = Rotation.from_rotvec([0.5, -2.0, 1.0]).as_matrix()
    >>> T = descriptor_poses(P, P @ R.T + 1.0)
    >>> T.shape[1:], bool(np.abs(T[0, :3, :3] - R).max() < 0.05), bool(np.abs(T[0, :3, 3] - 1.0).max() < 0.05)  # near: to be polished
    ((4, 4), True, True)
    """
    return descriptor_matches(source, target, normals=normals, describe=describe).poses(count=count, trials=trials, seed=seed)


class Proposal(NamedTuple):
    """What a proposer (``verify``'s ``propose``) returns: full poses ``[J, 4, 4]`` to polish and rank with
    the other hypotheses, optionally how many descriptor matches any poses ``[K, 4, 4]`` explain
    (``[K]``), which then decides among the polished poses (:func:`~equivreg.registration.rank`), and
    whether the poses start on the overlap (``capped``): their polish then drops matches beyond
    ``MATCH_CAP`` from its first step, not only from ``CAP_AFTER`` (docs/tuning.md, ``CAP_AFTER``)."""

    poses: np.ndarray
    support: Callable[[np.ndarray], np.ndarray] | None = None
    capped: bool = False


def descriptor_proposal(source: np.ndarray, target: np.ndarray, *, normals: tuple[np.ndarray | None, np.ndarray | None] = (None, None),
                        seed: int = 0, describe: Describer | None = None) -> Proposal:
    """:func:`descriptor_poses` and the support of their matches, as a :class:`Proposal` of poses on the
    overlap (``capped``: matched on clouds denser than the scored ones, they are as close as their spacing)."""
    matches = descriptor_matches(source, target, normals=normals, describe=describe)
    return Proposal(matches.poses(seed=seed), matches.support, capped=True)
