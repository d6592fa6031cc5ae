"""The SO(3)-equivariant VN-ResNet-PointNet encoder ``[B, N, 3] -> Q [B, C, 3]`` and its presets."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from ._config import DictConfig

from ..nn import BALLS, EdgeInit, VNLeakyReLU, VNLinear, VNMaxPool, VNMeanPool, VNResnetBlock

__all__ = ["EncoderConfig", "ENCODER_PRESETS", "KERNEL_RADIUS", "VNResnetPointnet"]


@dataclass(frozen=True)
class EncoderConfig(DictConfig):
    _what = "encoder config"
    """Architecture of :class:`VNResnetPointnet`.

    Attributes:
        hidden: ``H``, VN channels of each residual block (the released code's ``hidden_dim / 3``).
        c_dim: ``C``, channels of the output feature ``Q ∈ R^{C×3}`` (the released code's ``c_dim / 3``).
        k: neighbours of the edge-convolution input layer.
        radius: ``None`` for kNN neighbourhoods, else the ball radius of ``ball``
            (in normalised units: equivreg scales clouds to an RMS radius of 0.5).
        ball: with ``radius``: ``"random"``, ``k`` random points in the ball (the supplement's ball
            sampling); ``"kernel"``, every point in it weighted by ``1 − d²/r²`` — continuous in the
            points, deterministic and order-free (:func:`~equivreg.nn.kernel_centroids`).
        pooling: ``"mean"`` (the paper) or ``"max"`` (VN max pooling) over points.
        n_blocks: residual blocks (the paper: 5).
        zero_init_residual: zero the last linear map of each residual block, as OccNet/the released
            code do. Off by default: with it an untrained network is nearly linear and its features
            nearly rank 1, which makes even rotated copies ill-conditioned.
    """

    hidden: int = 128
    c_dim: int = 64
    k: int = 20
    radius: float | None = None
    ball: Literal["random", "kernel"] = "random"
    pooling: Literal["mean", "max"] = "mean"
    n_blocks: int = 5
    zero_init_residual: bool = False

    def __post_init__(self) -> None:
        if self.pooling not in ("mean", "max"):
            raise ValueError(f"pooling must be 'mean' or 'max', got {self.pooling!r}")
        if min(self.hidden, self.c_dim, self.k, self.n_blocks) < 1:
            raise ValueError(f"hidden, c_dim, k and n_blocks must be positive: {self}")
        if self.ball not in BALLS:
            raise ValueError(f"ball must be one of {BALLS}, got {self.ball!r}")
        if self.radius is not None and self.radius <= 0:
            raise ValueError(f"radius must be positive or None, got {self.radius}")


    def same_weights(self, other: EncoderConfig) -> bool:
        """Whether ``other`` has this architecture's weights: equal but for the neighbourhood
        (``k``, ``radius``, ``ball``), which the weights do not depend on (a fine-tune may change it).

        >>> ENCODER_PRESETS["tiny"].same_weights(ENCODER_PRESETS["tiny-kernel"])
        True
        """
        hood = {"k": 1, "radius": None, "ball": "random"}
        return dataclasses.replace(self, **hood) == dataclasses.replace(other, **hood)



#: The ``kernel`` neighbourhoods' radius (normalised units). From the closed form alone on 60 ModelNet40
#: subset shapes at 180° with the ``tiny`` weights trained on kNN, untouched (2026-12-17, the
#: ablation's ``equivreg(kernel)`` over radii 0.4 / 0.5): noise σ = 0.01, 4.18 / 3.35° mean against kNN's 13.88°;
#: the untrained encoder's error falls too as the radius grows from 0.2 to 0.4 (hard balls: 10.0, 6.7, 4.6°
#: against kNN's 17.2°). Wider balls blur the shape (at 0.5 a ball holds a quarter of a typical object).
KERNEL_RADIUS = 0.5

#: Named architectures. ``paper`` is the released code (hidden_dim=1026, c_dim=513 scalars, i.e.
#: H=342, C=171 vectors); ``paper-c342`` is the C=342 the paper's text states. ``small`` and ``tiny``
#: are sized for 2-core CPUs from ``benchmarks/bench_encoder.py`` (see docs/model.md); ``tiny-kernel`` is
#: ``tiny`` with :data:`KERNEL_RADIUS` kernel neighbourhoods (the same weights). All use mean pooling
#: as the paper: VN max pooling conditions untrained features better (singular-value ratio of Q
#: ≈ 1 : 0.35 vs 1 : 0.18 here) but its argmax flips under float32 rounding (measured: 2° errors on
#: 2 of 63 rotated copies), so it stays an option (``pooling="max"``) for training to evaluate.
ENCODER_PRESETS: dict[str, EncoderConfig] = {
    "paper": EncoderConfig(hidden=342, c_dim=171),
    "paper-c342": EncoderConfig(hidden=342, c_dim=342),
    "small": EncoderConfig(hidden=128, c_dim=64),
    "tiny": EncoderConfig(hidden=64, c_dim=32),
    "tiny-kernel": EncoderConfig(hidden=64, c_dim=32, radius=KERNEL_RADIUS, ball="kernel"),
}


class VNResnetPointnet(nn.Module):
    """VN-ResNet-PointNet: edge-conv lift, ``n_blocks`` VN residual blocks with pooled-feature
    concatenation between them, a global pool and a final ``VNLinear`` to ``C`` channels.

    ``forward(points [B, N, 3]) -> Q [B, C, 3]`` with ``f(P Rᵀ) = f(P) Rᵀ`` for every rotation and
    ``f`` invariant to the order of points. Rotations are about the origin: centre the clouds first.
    """

    def __init__(self, config: EncoderConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or EncoderConfig()
        h = cfg.hidden
        self.edge = EdgeInit(2 * h, k=cfg.k, radius=cfg.radius, ball=cfg.ball)
        self.blocks = nn.ModuleList(VNResnetBlock(2 * h, h) for _ in range(cfg.n_blocks))
        if cfg.pooling == "max":
            self.pools = nn.ModuleList(VNMaxPool(h) for _ in range(cfg.n_blocks))
        else:
            self.pools = nn.ModuleList(VNMeanPool() for _ in range(cfg.n_blocks))
        self.actvn = VNLeakyReLU(h, negative_slope=0.0)
        self.fc_c = VNLinear(h, cfg.c_dim)
        if cfg.zero_init_residual:
            for block in self.blocks:
                nn.init.zeros_(block.fc_1.weight)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        if points.dim() != 3 or points.shape[-1] != 3:
            raise ValueError(f"expected points [B, N, 3], got {tuple(points.shape)}")
        if points.shape[1] <= self.config.k:
            raise ValueError(f"need more than k={self.config.k} points per cloud, got {points.shape[1]}")
        net = self.blocks[0](self.edge(points))  # [B, 2H, 3, N] -> [B, H, 3, N]
        for pool, block in zip(self.pools, self.blocks[1:]):
            net = block(net, pooled=pool(net, keepdim=True))  # the block's input: [net, its pool], [B, 2H, 3, N]
        net = self.pools[-1](net)  # [B, H, 3]
        return self.fc_c(self.actvn(net))  # [B, C, 3]
