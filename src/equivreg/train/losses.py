"""Training losses: occupancy BCE on logits and the chordal registration loss through Horn/Kabsch."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..geometry import Alignment, chordal_distance, kabsch

__all__ = ["occupancy_loss", "registration_loss", "consistency_loss", "conditioning_loss", "occupancy_iou"]


def occupancy_loss(logits: torch.Tensor, occupancy: torch.Tensor, balanced: bool = False) -> torch.Tensor:
    """Binary cross-entropy of occupancy ``logits [B, T]`` against labels ``[B, T]`` in {0, 1}: the
    mean over all queries, or with ``balanced`` the mean of the occupied queries' mean and the empty
    queries' mean (over the batch).

    Uniform queries of thin solids are 0.2–12 % occupied (ModelNet10 grids): the plain mean is met
    first by calling everything empty, where a small model stays for hundreds of steps (measured:
    `tiny`, 8 shapes, IoU 0 after 300 steps plain, 0.27 balanced; docs/training.md).

    >>> logits = torch.tensor([[4.0, -4.0, -4.0, -4.0]])
    >>> labels = torch.tensor([[1.0, 0.0, 0.0, 0.0]])
    >>> bool(occupancy_loss(logits, labels, balanced=True) > 0)
    True
    """
    target = occupancy.to(logits.dtype)
    if not balanced:
        return F.binary_cross_entropy_with_logits(logits, target)
    per_query = F.binary_cross_entropy_with_logits(logits, target, reduction="none")
    positive = target > 0.5
    means = [per_query[mask].mean() for mask in (positive, ~positive) if bool(mask.any())]
    return torch.stack(means).mean()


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


def consistency_loss(q_source: torch.Tensor, q_target: torch.Tensor, rotation: torch.Tensor) -> torch.Tensor:
    """How far two clouds' features ``[B, C, 3]`` are from rotating into each other:
    ``‖Q_t − Q_s R_gtᵀ‖²_F / ½(‖Q_s‖²_F + ‖Q_t‖²_F)`` (mean over the batch; 0 to 4, scale-free).

    If it is 0 and ``Q`` has rank 3, the closed-form alignment returns ``R_gt`` exactly; unlike the
    chordal loss, its gradient reaches every channel directly, not only through the alignment's three
    degrees of freedom. Rotation-invariant; pair it with :func:`conditioning_loss`, which keeps it from
    being met by features that collapse onto one axis.

    >>> q = torch.randn(2, 8, 3, dtype=torch.float64)
    >>> R = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64).expand(2, 3, 3)
    >>> float(consistency_loss(q, q @ R.transpose(-1, -2), R)) < 1e-20
    True
    """
    q_s, q_t = q_source.to(torch.float64), q_target.to(torch.float64)
    diff = q_t - q_s @ rotation.to(torch.float64).transpose(-1, -2)  # [B, C, 3]
    scale = 0.5 * (q_s.square().sum(dim=(-1, -2)) + q_t.square().sum(dim=(-1, -2)))
    return (diff.square().sum(dim=(-1, -2)) / scale.clamp_min(1e-300)).mean()


def conditioning_loss(q: torch.Tensor, target: float = 0.25) -> torch.Tensor:
    """Hinge on the conditioning of the features ``q [B, C, 3]``: ``mean(relu(log(target · s1 / s3)))``
    with ``s1 ≥ s2 ≥ s3`` the singular values of ``q``. Zero once ``s3 / s1 ≥ target``.

    Rotation-invariant (``q Rᵀ`` has the same singular values). Mean-pooled VN features tend to
    collapse towards rank 1 (measured: ``s3 / s1`` ≈ 0.002 after occupancy training), which leaves the
    rotation about the dominant axis to noise; this term pushes the weak directions up while the
    registration loss makes them consistent. The eigenvalues of the 3×3 Gram ``qᵀq`` are
    differentiable without the ``1 / (λi − λj)`` terms of eigenvectors.

    >>> q = torch.eye(3, dtype=torch.float64).repeat(1, 2, 1)  # [1, 6, 3], perfectly conditioned
    >>> float(conditioning_loss(q)) == 0.0
    True
    >>> bool(conditioning_loss(torch.tensor([[[1.0, 0, 0], [0, 0.5, 0], [0, 0, 0.01]]])) > 0)
    True
    """
    gram = q.transpose(-1, -2).to(torch.float64) @ q.to(torch.float64)  # [B, 3, 3]
    lam = torch.linalg.eigvalsh(gram).clamp_min(1e-300)  # ascending: s3², s2², s1²
    return F.relu(math.log(target) - 0.5 * torch.log(lam[:, 0] / lam[:, 2])).mean()


def occupancy_iou(logits: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
    """IoU of ``logits > 0`` against the labels, per shape ``[B]`` (1 where both are empty)."""
    pred, true = logits > 0, occupancy > 0.5
    inter = (pred & true).sum(dim=-1).float()
    union = (pred | true).sum(dim=-1).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))
