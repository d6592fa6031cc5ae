"""Training losses: occupancy BCE on logits and the chordal registration loss through Horn/Kabsch."""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ..geometry import Alignment, chordal_distance, kabsch

__all__ = ["occupancy_loss", "registration_loss", "occupancy_iou"]


def occupancy_loss(logits: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
    """Mean binary cross-entropy of occupancy ``logits [B, T]`` against labels ``[B, T]`` in {0, 1}."""
    return F.binary_cross_entropy_with_logits(logits, occupancy.to(logits.dtype))


def registration_loss(q_source: torch.Tensor, q_target: torch.Tensor, rotation: torch.Tensor) -> tuple[torch.Tensor, Alignment]:
    """The paper's ``‖R_gtᵀ R_est − I‖²_F`` (mean over the batch), ``R_est`` from the features
    ``[B, C, 3]`` in closed form. The solve is float64 with a damped backward (finite gradients when
    singular values are close); also returns the alignment for logging its conditioning.

    >>> q = torch.randn(2, 8, 3, dtype=torch.float64)
    >>> loss, _ = registration_loss(q, q, torch.eye(3, dtype=torch.float64).expand(2, 3, 3))
    >>> float(loss) < 1e-20
    True
    """
    alignment = kabsch(q_source, q_target, center=False)
    return chordal_distance(alignment.rotation, rotation.to(alignment.rotation.dtype)).mean(), alignment


def occupancy_iou(logits: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
    """IoU of ``logits > 0`` against the labels, per shape ``[B]`` (1 where both are empty)."""
    pred, true = logits > 0, occupancy > 0.5
    inter = (pred & true).sum(dim=-1).float()
    union = (pred | true).sum(dim=-1).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))
