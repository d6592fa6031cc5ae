"""Registration metrics: isotropic rotation error (as RPM-Net), recalls, translation error, and a
symmetry-insensitive modified Chamfer distance to the clean surface."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from scipy.spatial import cKDTree

from ..geometry import rotation_error_deg

__all__ = ["rotation_errors", "translation_errors", "modified_chamfer", "summarize"]


def rotation_errors(R_est: np.ndarray, R_gt: np.ndarray) -> np.ndarray:
    """``acos((tr(R_estᵀ R_gt) − 1) / 2)`` in degrees per pair ``[P]`` (computed stably).

    >>> Rz = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> bool(np.allclose(rotation_errors(np.stack([np.eye(3), Rz]), np.stack([np.eye(3), np.eye(3)])), [0.0, 90.0]))
    True
    """
    return rotation_error_deg(torch.tensor(np.asarray(R_est, dtype=np.float64)), torch.tensor(np.asarray(R_gt, dtype=np.float64))).numpy()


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


def summarize(rot_err: Sequence[float], trans_err: Sequence[float], chamfer: Sequence[float]) -> dict[str, float]:
    """The per-(method, max angle) record of a benchmark table.

    >>> abs(summarize([0.5, 3.0, 20.0], [0.0, 0.1, 0.2], [0.0, 0.0, 0.3])["recall_5deg"] - 2 / 3) < 1e-12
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
        "n": int(len(r)),
    }
