"""Vector Neuron layers (Deng et al. 2021) on features ``[B, C, 3, ...]``.

A VN feature holds ``C`` channels, each a 3-vector; a rotation acts on the vector axis (dim 2) as
``V ↦ V R``. Every layer here commutes with that action; the channel mixing never touches the
vector axis.
"""

from __future__ import annotations

import math

import torch
from torch import nn

__all__ = [
    "VNLinear",
    "VNLeakyReLU",
    "VNLinearLeakyReLU",
    "VNBatchNorm",
    "VNMaxPool",
    "VNMeanPool",
    "VNInvariant",
    "VNResnetBlock",
]

EPS = 1e-6


def _channel_matmul(weight: torch.Tensor, x: torch.Tensor, pooled: torch.Tensor | None = None) -> torch.Tensor:
    """``weight [O, C] · x [B, C, 3, ...] -> [B, O, 3, ...]`` as one batched matmul; with ``pooled``
    ``[B, P, 3, 1]`` (one vector set per cloud) the input is ``cat([x, pooled])`` (:func:`_with_pooled`,
    ``C`` = x's + P) and the pooled part's product is taken once per cloud, not once per point.

    An explicit ``bmm`` over the expanded (stride-0) weight: ``torch.matmul(weight, x)`` with a
    parameter folds ``x`` into 2-D through transposed copies, which made the encoder 2x slower.
    """
    b, c = x.shape[:2]
    w = weight if pooled is None else weight[:, :c]
    out = torch.bmm(w.expand(b, -1, -1), x.reshape(b, c, -1)).reshape(b, weight.shape[0], *x.shape[2:])  # [B, O, 3, ...]
    return out if pooled is None else out.add_(_channel_matmul(weight[:, c:], pooled))  # in place: bmm keeps no output for its gradient


def _with_pooled(x: torch.Tensor, pooled: torch.Tensor | None) -> torch.Tensor:
    """``cat([x, pooled expanded over the points])`` along channels (``x`` itself for ``None``)."""
    return x if pooled is None else torch.cat([x, pooled.expand(-1, -1, -1, x.shape[-1])], dim=1)


def _init_weight(out_channels: int, in_channels: int) -> nn.Parameter:
    # Same distribution as nn.Linear's default: U(-1/√in, 1/√in).
    bound = 1.0 / math.sqrt(in_channels)
    return nn.Parameter(torch.empty(out_channels, in_channels).uniform_(-bound, bound))


class VNLinear(nn.Module):
    """Channel mixing ``W V`` without bias: ``[B, C_in, 3, ...] -> [B, C_out, 3, ...]``."""

    def __init__(self, in_channels: int, out_channels: int) -> None:
        super().__init__()
        self.in_channels, self.out_channels = in_channels, out_channels
        self.weight = _init_weight(out_channels, in_channels)  # [C_out, C_in]

    def forward(self, x: torch.Tensor, pooled: torch.Tensor | None = None) -> torch.Tensor:
        """``pooled``: see :func:`_channel_matmul` (the input is then ``cat([x, pooled])``)."""
        return _channel_matmul(self.weight, x, pooled)

    def extra_repr(self) -> str:
        return f"{self.in_channels}, {self.out_channels}"


def _vector_dot(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """``⟨a, b⟩`` over the vector axis (dim 2) of ``[B, C, 3, ...]``: ``[B, C, 1, ...]``, as three
    multiply-adds of the components (2x ``torch.linalg.vecdot`` on CPU, which forms the ``[B, C, 3, ...]``
    product first)."""
    out = a[:, :, 0:1] * b[:, :, 0:1]
    out.addcmul_(a[:, :, 1:2], b[:, :, 1:2])
    return out.addcmul_(a[:, :, 2:3], b[:, :, 2:3])


def _vn_leaky_relu(p: torch.Tensor, d: torch.Tensor, negative_slope: float) -> torch.Tensor:
    """Keep ``p`` where ``⟨p, d⟩ ≥ 0``; elsewhere remove (a fraction ``1 − slope`` of) its component along ``d``."""
    dot = _vector_dot(p, d)  # [B, C, 1, ...]
    d_norm_sq = _vector_dot(d, d)
    coeff = dot.clamp_(max=0.0).div_(d_norm_sq.add_(EPS))  # 0 where ⟨p, d⟩ ≥ 0; in place on the fresh dot products
    return torch.addcmul(p, coeff, d, value=-(1.0 - negative_slope))  # one fused pass (2-3x faster on CPU)


class VNLeakyReLU(nn.Module):
    """VN leaky ReLU with a learned direction ``d = U V`` per channel (or one shared direction).

    ``negative_slope=0`` is the VN-ReLU: the half-space ``⟨v, d⟩ < 0`` is projected onto the plane ⟂ d.
    """

    def __init__(self, channels: int, negative_slope: float = 0.2, share_nonlinearity: bool = False) -> None:
        super().__init__()
        self.negative_slope = float(negative_slope)
        self.direction = _init_weight(1 if share_nonlinearity else channels, channels)  # [C or 1, C]

    def forward(self, x: torch.Tensor, pooled: torch.Tensor | None = None) -> torch.Tensor:
        """``pooled``: see :func:`_channel_matmul` (the input is then ``cat([x, pooled])``)."""
        return _vn_leaky_relu(_with_pooled(x, pooled), _channel_matmul(self.direction, x, pooled), self.negative_slope)

    def extra_repr(self) -> str:
        return f"{self.direction.shape[1]}, negative_slope={self.negative_slope}"


class VNLinearLeakyReLU(nn.Module):
    """``VNLinear`` then a VN leaky ReLU whose direction is predicted from the layer's input."""

    def __init__(self, in_channels: int, out_channels: int, negative_slope: float = 0.2) -> None:
        super().__init__()
        self.linear = VNLinear(in_channels, out_channels)
        self.direction = _init_weight(out_channels, in_channels)
        self.negative_slope = float(negative_slope)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return _vn_leaky_relu(self.linear(x), _channel_matmul(self.direction, x), self.negative_slope)


class VNBatchNorm(nn.Module):
    """Batch norm of the vector norms, the directions kept: ``v ↦ v · BN(‖v‖) / ‖v‖``.

    The norm is ``sqrt(‖v‖² + eps)``, so zero vectors stay zero and have finite gradients.
    """

    def __init__(self, channels: int, eps: float = EPS, momentum: float = 0.1) -> None:
        super().__init__()
        self.eps = eps
        self.bn = nn.BatchNorm1d(channels, momentum=momentum)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        norm = (_vector_dot(x, x).squeeze(2) + self.eps).sqrt()  # [B, C, ...]
        b, c = norm.shape[:2]
        norm_bn = self.bn(norm.reshape(b, c, -1)).reshape(norm.shape)
        return x * (norm_bn / norm).unsqueeze(2)


class VNMeanPool(nn.Module):
    """Mean over the last (points) axis: ``[B, C, 3, N] -> [B, C, 3]`` (``keepdim`` keeps ``N=1``)."""

    def forward(self, x: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
        return x.mean(dim=-1, keepdim=keepdim)


class VNMaxPool(nn.Module):
    """Per channel, the point whose vector projects furthest on a learned direction ``d = U V``.

    ``[B, C, 3, N] -> [B, C, 3]``: an equivariant max, since ``⟨v R, d R⟩ = ⟨v, d⟩``.
    """

    def __init__(self, channels: int) -> None:
        super().__init__()
        self.direction = _init_weight(channels, channels)

    def forward(self, x: torch.Tensor, keepdim: bool = False) -> torch.Tensor:
        d = _channel_matmul(self.direction, x)
        score = _vector_dot(x, d).squeeze(2)  # [B, C, N]
        idx = score.argmax(dim=-1)  # [B, C]
        b, c = idx.shape
        out = x.gather(-1, idx.reshape(b, c, 1, 1).expand(b, c, 3, 1))  # [B, C, 3, 1]
        return out if keepdim else out.squeeze(-1)


class VNInvariant(nn.Module):
    """The VN invariant layer: project ``V`` on an equivariant frame predicted from ``V`` itself.

    Returns ``(invariant [B, C, 3, ...], frame [B, 3, 3, ...])``; the frame's rows rotate with the input,
    so ``V · frameᵀ`` does not. With ``orthonormal=True`` (default) the frame is Gram–Schmidt of two
    predicted vectors and their cross product.
    """

    def __init__(self, channels: int, orthonormal: bool = True, negative_slope: float = 0.2) -> None:
        super().__init__()
        c2, c4 = max(channels // 2, 1), max(channels // 4, 1)
        self.orthonormal = orthonormal
        self.vn1 = VNLinearLeakyReLU(channels, c2, negative_slope)
        self.vn2 = VNLinearLeakyReLU(c2, c4, negative_slope)
        self.to_frame = VNLinear(c4, 2 if orthonormal else 3)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        z = self.to_frame(self.vn2(self.vn1(x)))  # [B, 2|3, 3, ...]
        if self.orthonormal:
            u1 = z[:, 0] / (z[:, 0].norm(dim=1, keepdim=True) + EPS)  # [B, 3, ...]
            v2 = z[:, 1] - (z[:, 1] * u1).sum(dim=1, keepdim=True) * u1
            u2 = v2 / (v2.norm(dim=1, keepdim=True) + EPS)
            u3 = torch.cross(u1, u2, dim=1)
            z = torch.stack([u1, u2, u3], dim=1)  # [B, 3 (frame rows), 3, ...]
        invariant = torch.einsum("bci...,bki...->bck...", x, z)
        return invariant, z


class VNResnetBlock(nn.Module):
    """OccNet's ResnetBlockFC in VN form: ``x + fc1(relu(fc0(relu(x))))`` (linear shortcut if widths differ)."""

    def __init__(self, size_in: int, size_out: int | None = None, negative_slope: float = 0.0) -> None:
        super().__init__()
        size_out = size_in if size_out is None else size_out
        size_h = min(size_in, size_out)
        self.actvn_0 = VNLeakyReLU(size_in, negative_slope)
        self.fc_0 = VNLinear(size_in, size_h)
        self.actvn_1 = VNLeakyReLU(size_h, negative_slope)
        self.fc_1 = VNLinear(size_h, size_out)
        self.shortcut = VNLinear(size_in, size_out) if size_in != size_out else None

    def forward(self, x: torch.Tensor, pooled: torch.Tensor | None = None) -> torch.Tensor:
        """``x`` ``[B, C_in, 3, N]``; or, with ``pooled`` ``[B, P, 3, 1]`` (one set of vectors per cloud),
        the block's input is ``cat([x, pooled])`` along channels (``C_in = x's + P``): the maps that are
        linear in it (the first direction, the shortcut) then act on the pooled part once per cloud,
        not once per point — the same result, ~30 % fewer multiply-adds."""
        dx = self.fc_1(self.actvn_1(self.fc_0(self.actvn_0(x, pooled))))
        return dx.add_(_with_pooled(x, pooled) if self.shortcut is None else self.shortcut(x, pooled))  # in place: a fresh product
