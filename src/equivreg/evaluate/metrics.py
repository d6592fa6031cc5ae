"""Registration metrics: isotropic rotation error (as RPM-Net), recalls, translation error, a
symmetry-insensitive modified Chamfer distance to the clean surface and a recall by it, and
3DMatch's registration recall (RMSE of the ground-truth correspondences, from ``gt.info``)."""

from __future__ import annotations

from collections import defaultdict
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..geometry import matrix_to_quaternion, relative_angle_deg

__all__ = [
    "CHAMFER_RECALL", "RMSE_RECALL_M", "RECALL_RE_DEG", "RECALL_TE_M", "rotation_errors", "translation_errors", "modified_chamfer",
    "chamfer_right", "transformation_rmse", "registration_recall", "summarize", "summarize_registration", "flag_rates",
]

#: ``recall_chamfer``: a pair is right when its modified Chamfer distance exceeds the ground truth's
#: by at most this fraction of the clean target's squared RMS radius. Neither RPM-Net nor
#: GeoTransformer thresholds it (both report the mean), so it is calibrated here: 0.01 is the
#: median excess of a 10° rotation error on ModelNet40 (36 noisy pairs: 0.010 r²; 5°: 0.003 r²,
#: 20°: 0.037 r²), against a truth's own distance (noise, sampling) of about 0.005 r².
CHAMFER_RECALL = 0.01
#: 3DMatch's registration recall (Zeng et al. 2017, after the Redwood benchmark of Choi et al. 2015;
#: as Predator and GeoTransformer evaluate it): correspondence RMSE at most 0.2 m.
RMSE_RECALL_M = 0.2
#: The recall of FCGF / Deep Global Registration (Choy et al. 2019, 2020): RE < 15° and TE < 30 cm.
RECALL_RE_DEG, RECALL_TE_M = 15.0, 0.30


def rotation_errors(R_est: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """``acos((tr(R_estᵀ R_gt) − 1) / 2)`` in degrees per pair ``[P]`` (computed stably).

    >>> Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> bool(np.allclose(rotation_errors(np.stack([np.eye(3), Rz]), np.stack([np.eye(3), np.eye(3)])), [0.0, 90.0]))
    True
    """
    return relative_angle_deg(R_est, R_gt)


def translation_errors(t_est: np.ndarray, t_gt: np.ndarray) -> np.ndarray:
    """Euclidean norm of the translation error per pair ``[P]``."""
    return np.linalg.norm(np.asarray(t_est) - np.asarray(t_gt), axis=-1)


def modified_chamfer(aligned_source: np.ndarray, target: np.ndarray, clean_target: np.ndarray, clean_source_aligned: np.ndarray) -> float:
    """RPM-Net's modified Chamfer distance: mean squared distance from the source moved by the
    estimate to the clean surface in the target frame, plus from the target's points to the clean
    source surface moved by the estimate. Any rotation that maps the shape onto itself scores as
    well as the true one, so symmetric shapes (bowls, vases) are not penalised for another of their
    equivalent poses.

    >>> p = np.random.default_rng(0).normal(size=(100, 3))
    >>> modified_chamfer(p, p, p, p) == 0.0
    True
    """
    a = cKDTree(clean_target).query(aligned_source)[0]
    b = cKDTree(clean_source_aligned).query(target)[0]
    return float((a**2).mean() + (b**2).mean())


def chamfer_right(chamfer: float, chamfer_truth: float, clean_target: np.ndarray) -> bool:
    """Whether an estimate's modified Chamfer distance exceeds the ground truth pose's by at most
    :data:`CHAMFER_RECALL` ``· r²``, ``r`` the RMS distance of ``clean_target [S, 3]`` to its centroid.
    Relative to the truth's own distance, so that noise, sampling and partial overlap (target points
    far from the clean source) are not counted as misalignment.

    >>> p = np.random.default_rng(0).normal(size=(100, 3))
    >>> chamfer_right(0.005, 0.0, p), chamfer_right(1.0, 0.99, p), chamfer_right(0.5, 0.0, p)
    (True, True, False)
    """
    c = clean_target - clean_target.mean(axis=0)
    return bool(chamfer - chamfer_truth <= CHAMFER_RECALL * float((c**2).sum(axis=1).mean()))


def transformation_rmse(delta: np.ndarray, information: np.ndarray) -> float:
    """3DMatch's approximate RMSE of a pair's correspondences under the error ``delta = T_gt⁻¹ · T_est``
    ``[4, 4]`` (both mapping fragment ``j`` into ``i``): ``sqrt(ξᵀ Σ ξ / Σ₀₀)``, ``ξ = (t, q_x, q_y, q_z)``
    of ``delta`` (unit quaternion, ``w ≥ 0``), ``Σ`` the pair's ``gt.info`` matrix, whose ``Σ₀₀`` is the
    number of correspondences. As the toolbox's ``mrComputeTransformationError`` and Predator's
    ``computeTransformationErr``; ``Σ`` linearises the rotation by its rotation vector ``ω`` while
    ``q_xyz ≈ ω / 2``, so the rotation weighs a quarter of its exact share, as in every published number.

    >>> bool(transformation_rmse(np.eye(4), np.eye(6)) == 0.0)
    True
    """
    q = matrix_to_quaternion(torch.tensor(delta[:3, :3], dtype=torch.float64)).numpy()
    xi = np.concatenate([delta[:3, 3], q[1:]])
    return float(np.sqrt(max(float(xi @ information @ xi), 0.0) / information[0, 0]))


def registration_recall(right: Sequence[bool], scenes: Sequence[str], fragments: Sequence[tuple[int, int]]) -> float | None:
    """3DMatch's protocol: per scene, the fraction of its non-consecutive pairs (``|i − j| > 1``; the
    consecutive ones are too easy) that are ``right``, averaged over the scenes; ``None`` without such a pair.

    >>> registration_recall([True, False, True, True], ["a", "a", "a", "b"], [(0, 2), (0, 3), (0, 1), (4, 9)]) == (1 / 2 + 1) / 2
    True
    """
    by_scene: dict[str, list[bool]] = defaultdict(list)
    for ok, scene, (i, j) in zip(right, scenes, fragments):
        if abs(i - j) > 1:
            by_scene[scene].append(bool(ok))
    return float(np.mean([np.mean(v) for v in by_scene.values()])) if by_scene else None


def summarize_registration(rmse: Sequence[float], rot_err: Sequence[float], trans_err: Sequence[float], scenes: Sequence[str],
                           fragments: Sequence[tuple[int, int]]) -> dict[str, Any]:
    """The 3DMatch additions to a record: ``registration_recall`` (RMSE ≤ :data:`RMSE_RECALL_M`, as the
    toolbox's ``p <= err2``), ``recall_re15_te30`` (rotation error < :data:`RECALL_RE_DEG` and translation
    error in metres < :data:`RECALL_TE_M`, both in the fragments' frames), both by
    :func:`registration_recall`, the median translation error ``median_te_m`` (metres, every pair) and
    the per-pair ``rmse`` (metres, in the pairs' order)."""
    r, re, te = (np.asarray(x, dtype=np.float64) for x in (rmse, rot_err, trans_err))
    return {
        "registration_recall": registration_recall(r <= RMSE_RECALL_M, scenes, fragments),
        "recall_re15_te30": registration_recall((re < RECALL_RE_DEG) & (te < RECALL_TE_M), scenes, fragments),
        "median_te_m": float(np.median(te)),
        "rmse": [float(x) for x in r],
    }


def summarize(rot_err: Sequence[float], trans_err: Sequence[float], chamfer: Sequence[float], chamfer_ok: Sequence[bool]) -> dict[str, float]:
    """The per-(method, max angle) record of a benchmark table; ``chamfer_ok`` per pair by :func:`chamfer_right`.

    >>> abs(summarize([0.5, 3.0, 20.0], [0.0, 0.1, 0.2], [0.0, 0.0, 0.3], [True, True, False])["recall_5deg"] - 2 / 3) < 1e-12
    True
    """
    r = np.asarray(rot_err, dtype=np.float64)
    return {
        "mean_deg": float(r.mean()),
        "median_deg": float(np.median(r)),
        "recall_1deg": float((r <= 1.0).mean()),
        "recall_5deg": float((r <= 5.0).mean()),
        "recall_10deg": float((r <= 10.0).mean()),
        "translation_err": float(np.mean(trans_err)),
        "chamfer": float(np.mean(chamfer)),
        "recall_chamfer": float(np.mean(np.asarray(chamfer_ok, dtype=bool))),
        "n": int(len(r)),
    }


def flag_rates(flagged: Sequence[bool], wrong: Sequence[bool]) -> dict[str, float | None]:
    """How a failure flag does: the fraction of wrong results it flags (``flag_catches``) and of right
    ones it flags too (``flag_false``); ``None`` where there are none of that kind.

    >>> flag_rates([True, False, True, False], [True, True, False, False]) == {"flag_catches": 0.5, "flag_false": 0.5}
    True
    """
    f, w = np.asarray(flagged, dtype=bool), np.asarray(wrong, dtype=bool)
    return {"flag_catches": float(f[w].mean()) if w.any() else None, "flag_false": float(f[~w].mean()) if (~w).any() else None}
