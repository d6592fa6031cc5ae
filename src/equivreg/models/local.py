"""Per-point descriptors of the overlap: a local VN network, read out invariantly ``[B, N, 3] -> [B, N, D]``.

The global feature ``Q`` of a cloud changes when part of it is missing (it pools over every point);
a descriptor of each point's surroundings does not, away from the cut. :class:`VNLocalDescriptor` sees
only offsets between points (no centroid, no absolute position), so its output is invariant to
translations, and VN layers and a VN invariant read-out make it invariant to rotations: matched between
two clouds, it proposes poses as FPFH does (:mod:`equivreg.registration.correspondence`), and can be
trained for it (:func:`equivreg.train.descriptor_loss`).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from ..nn import VNEdgeConv, VNInvariant, VNLinearLeakyReLU, knn_indices, neighbour_features
from ._config import DictConfig

__all__ = ["LocalConfig", "VNLocalDescriptor"]


@dataclass(frozen=True)
class LocalConfig(DictConfig):
    _what = "local descriptor config"
    """Architecture of :class:`VNLocalDescriptor` (lengths in normalised units: RMS radius 0.5).

    Attributes:
        channels: VN channels of each layer.
        dim: length of a descriptor.
        k: neighbours of the two edge convolutions.
        radius: the context ball a third layer averages the second's features over (weights
            ``1 − d²/r²``): ~2 % of a typical object's surface in a k-neighbourhood of 1024 points is
            too little to tell one flat patch from another.
    """

    channels: int = 32
    dim: int = 32
    k: int = 16
    radius: float = 0.3

    def __post_init__(self) -> None:
        if min(self.channels, self.dim, self.k) < 1 or self.radius <= 0:
            raise ValueError(f"channels, dim, k and radius must be positive: {self}")


class VNLocalDescriptor(nn.Module):
    """``forward(points [B, N, 3]) -> [B, N, D]`` unit descriptors, invariant to rotations and
    translations of the cloud and to the order of its points.

    Layers: edge features ``[x_j − x_i, m_i − x_i, (x_j − x_i) × (m_i − x_i)]`` (``m_i`` the neighbours'
    centroid) through a VN linear leaky ReLU, averaged over the ``k`` nearest; an edge convolution of
    those; the ball average of the second over ``radius``; a VN layer on the three; the VN invariant
    read-out (:class:`~equivreg.nn.VNInvariant`) and a two-layer MLP.

    >>> net = VNLocalDescriptor(LocalConfig(channels=8, dim=4, k=4))
    >>> net(torch.randn(2, 50, 3)).shape
    torch.Size([2, 50, 4])
    """

    def __init__(self, config: LocalConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or LocalConfig()
        c = cfg.channels
        self.lift = VNLinearLeakyReLU(3, c)
        self.edge = VNEdgeConv(c, c)
        self.mix = VNLinearLeakyReLU(3 * c, c)
        self.invariant = VNInvariant(c)
        self.head = nn.Sequential(nn.Conv1d(3 * c, 2 * cfg.dim, 1), nn.ReLU(), nn.Conv1d(2 * cfg.dim, cfg.dim, 1))

    def _ball_mean(self, x: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
        w = (1 - torch.cdist(points, points).square() / self.config.radius**2).clamp_min(0)  # [B, N, N], 1 on the diagonal
        return torch.einsum("bij,bcxj->bcxi", w / w.sum(dim=-1, keepdim=True), x)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"expected points [B, N, 3], got {tuple(points.shape)}")
        if points.shape[1] <= self.config.k:
            raise ValueError(f"need more than k={self.config.k} points per cloud, got {points.shape[1]}")
        idx = knn_indices(points, self.config.k)
        x = points.transpose(1, 2)[:, None]  # [B, 1, 3, N]
        offsets = neighbour_features(x, idx) - x[..., None]  # [B, 1, 3, N, k]
        centre = offsets.mean(dim=-1, keepdim=True).expand_as(offsets)
        lifted = self.lift(torch.cat([offsets, centre, torch.cross(offsets, centre, dim=2)], dim=1)).mean(dim=-1)  # [B, C, 3, N]
        edges = self.edge(lifted, idx)
        mixed = self.mix(torch.cat([lifted, edges, self._ball_mean(edges, points)], dim=1))
        z, _ = self.invariant(mixed)  # [B, C, 3, N]
        b, c, _, n = z.shape
        return F.normalize(self.head(z.reshape(b, 3 * c, n)), dim=1).transpose(1, 2)
