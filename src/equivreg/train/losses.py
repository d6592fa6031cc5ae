"""Training losses: occupancy BCE on logits and the chordal registration loss through Horn/Kabsch."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

from ..geometry import Alignment, axis_angle_to_matrix, chordal_distance, kabsch

__all__ = [
    "occupancy_loss", "registration_loss", "consistency_loss", "turn_loss", "conditioning_loss", "descriptor_loss", "occupancy_iou",
    "MATCH_POSITIVE", "MATCH_NEGATIVE", "MATCH_TEMPERATURE", "MATCH_ANCHORS",
]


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


def _residuals(q_s: torch.Tensor, q_t: torch.Tensor, rotations: torch.Tensor) -> torch.Tensor:
    """``‖Q_t − Q_s Rᵀ‖²_F / ½(‖Q_s‖²_F + ‖Q_t‖²_F)`` ``[B, K]`` of features ``[B, C, 3]`` (float64) under
    rotations ``[B, K, 3, 3]``."""
    diff = q_t[:, None] - q_s[:, None] @ rotations.transpose(-1, -2)  # [B, K, C, 3]
    scale = 0.5 * (q_s.square().sum(dim=(-1, -2)) + q_t.square().sum(dim=(-1, -2)))
    return diff.square().sum(dim=(-1, -2)) / scale.clamp_min(1e-300)[:, None]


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
    return _residuals(q_source.to(torch.float64), q_target.to(torch.float64), rotation.to(torch.float64)[:, None]).mean()


def _turns_about_axes(points: torch.Tensor) -> torch.Tensor:
    """The quarter, half and three-quarter turns ``[B, 9, 3, 3]`` about each principal axis of clouds
    ``[B, N, 3]`` (float64, no gradient): the near-symmetries of boxes, tables and cabinets."""
    p = points.detach().to(torch.float64)
    centred = p - p.mean(dim=1, keepdim=True)
    axes = torch.linalg.eigh(centred.transpose(1, 2) @ centred).eigenvectors.transpose(1, 2)  # [B, 3, 3]: rows
    angle = torch.tensor([0.5, 1.0, 1.5], dtype=torch.float64) * math.pi  # [3]
    return axis_angle_to_matrix((axes[:, :, None, :] * angle[:, None]).reshape(-1, 9, 3))  # each axis at each angle


def turn_loss(q_source: torch.Tensor, q_target: torch.Tensor, rotation: torch.Tensor, source_points: torch.Tensor,
              temperature: float = 0.1) -> torch.Tensor:
    """How far the true pose is from standing out among the source's turns about its own principal axes:
    the cross-entropy of ``softmax(−r / temperature)`` over ``R_gt`` and the nine ``R_gt F`` (``F`` a quarter,
    half or three-quarter turn about an axis of ``source_points`` ``[B, N, 3]``), the truth as the class,
    ``r`` the :func:`consistency_loss` residual of features ``[B, C, 3]`` (mean over the batch).

    Those turns are what the fit cannot tell from the truth on near-symmetric shapes and partial views
    (docs/benchmarks.md, "Partial objects: what a fit can tell"); where the features are to judge
    between such poses, the truth's residual must be the smallest among them, not merely small.

    >>> P = torch.randn(2, 64, 3, dtype=torch.float64) * torch.tensor([3.0, 2.0, 1.0], dtype=torch.float64)
    >>> q = torch.randn(2, 8, 3, dtype=torch.float64); eye = torch.eye(3, dtype=torch.float64).expand(2, 3, 3)
    >>> bool(turn_loss(q, q, eye, P) < turn_loss(q, q, eye, P, temperature=10.0))  # sharper where the truth fits
    True
    """
    q_s, q_t, R = q_source.to(torch.float64), q_target.to(torch.float64), rotation.to(torch.float64)
    candidates = torch.cat([R[:, None], R[:, None] @ _turns_about_axes(source_points)], dim=1)  # [B, 10, 3, 3]
    logits = -_residuals(q_s, q_t, candidates) / temperature
    return F.cross_entropy(logits, torch.zeros(len(logits), dtype=torch.long, device=logits.device))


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


#: A source point counts as seen in the target when the truth puts it within this distance of a target
#: point (normalised units, RMS radius 0.5: about the spacing of 720 points of a 70 % crop).
MATCH_POSITIVE = 0.03
#: Target points nearer than this to where the truth puts an anchor are neither its match nor a negative:
#: about two spacings — a pose from matches within ``RANSAC_INLIER`` spacings is as good as from exact ones.
MATCH_NEGATIVE = 0.12
#: The softmax temperature of :func:`descriptor_loss` over cosine similarities (FCGF / InfoNCE's usual 0.07).
MATCH_TEMPERATURE = 0.07
#: Anchors per pair of :func:`descriptor_loss` (the rest of the seen points are not used that step).
MATCH_ANCHORS = 256


def descriptor_loss(d_source: torch.Tensor, d_target: torch.Tensor, source_in_target: torch.Tensor,
                    target_points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """InfoNCE of per-point descriptors: for up to ``MATCH_ANCHORS`` source points that the truth puts within
    ``MATCH_POSITIVE`` of a target point, the cross-entropy of that point among every target point farther
    than ``MATCH_NEGATIVE`` (cosine similarities over ``MATCH_TEMPERATURE``). Returns the loss (mean over
    pairs with 8 such points or more, 0 without any) and the fraction of anchors whose most similar
    target point is their match.

    ``d_source`` ``[B, N, D]``, ``d_target`` ``[B, M, D]`` unit descriptors; ``source_in_target`` ``[B, N, 3]``
    the source points moved by the truth into the frame of ``target_points`` ``[B, M, 3]``.

    >>> t = torch.randn(1, 40, 3); d = torch.nn.functional.normalize(torch.randn(1, 40, 8), dim=-1)
    >>> loss, hit = descriptor_loss(d, d, t, t)  # every point its own match, told apart by random descriptors
    >>> bool(loss > 0), bool(hit > 0.9)
    (True, True)
    """
    losses, hits = [], []
    for ds, dt, moved, pt in zip(d_source, d_target, source_in_target.detach(), target_points.detach()):
        dist = torch.cdist(moved, pt)  # [N, M]
        nearest, match = dist.min(dim=1)
        seen = torch.nonzero(nearest < MATCH_POSITIVE).squeeze(1)
        if len(seen) < 8:
            continue
        anchors = seen[torch.randperm(len(seen), device=seen.device)[:MATCH_ANCHORS]]
        logits = ds[anchors] @ dt.T / MATCH_TEMPERATURE  # [A, M]
        ignored = dist[anchors] < MATCH_NEGATIVE
        ignored[torch.arange(len(anchors)), match[anchors]] = False
        logits = logits.masked_fill(ignored, float("-inf"))
        losses.append(F.cross_entropy(logits, match[anchors]))
        hits.append((logits.argmax(dim=1) == match[anchors]).float().mean())
    if not losses:
        zero = d_source.sum() * 0.0
        return zero, zero.detach()
    return torch.stack(losses).mean(), torch.stack(hits).mean().detach()


def occupancy_iou(logits: torch.Tensor, occupancy: torch.Tensor) -> torch.Tensor:
    """IoU of ``logits > 0`` against the labels, per shape ``[B]`` (1 where both are empty)."""
    pred, true = logits > 0, occupancy > 0.5
    inter = (pred & true).sum(dim=-1).float()
    union = (pred | true).sum(dim=-1).float()
    return torch.where(union > 0, inter / union.clamp_min(1), torch.ones_like(union))
