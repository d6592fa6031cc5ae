"""Occupancy decoders: ``logit(p | Q)`` from rotation-invariant features of a query ``p`` and the
equivariant shape feature ``Q``.

Per query: ``[⟨q_1, p⟩, …, ⟨q_C, p⟩, ‖p‖]`` (invariant, since ``p`` and ``Q`` rotate together); per
shape: an invariant code from the VN invariant layer (``Q`` projected on a frame predicted from
``Q``). ``cbn`` is the released code's decoder (ResNet blocks with conditional batch norm on the
code); ``simple`` is a lighter variant (the code added once, plain ResNet blocks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import torch
from torch import nn

from ._config import DictConfig

from ..nn import VNInvariant

__all__ = ["DecoderConfig", "DECODER_PRESETS", "OccupancyDecoder"]


@dataclass(frozen=True)
class DecoderConfig(DictConfig):
    _what = "decoder config"
    """Architecture of :class:`OccupancyDecoder` (``c_dim`` comes from the encoder)."""

    hidden: int = 128
    n_blocks: int = 5
    kind: Literal["cbn", "simple"] = "cbn"

    def __post_init__(self) -> None:
        if self.kind not in ("cbn", "simple"):
            raise ValueError(f"decoder kind must be 'cbn' or 'simple', got {self.kind!r}")
        if min(self.hidden, self.n_blocks) < 1:
            raise ValueError(f"hidden and n_blocks must be positive: {self}")




#: Decoders matching the encoder presets (``paper``: OccNet's hidden size 256).
DECODER_PRESETS: dict[str, DecoderConfig] = {
    "paper": DecoderConfig(hidden=256),
    "paper-c342": DecoderConfig(hidden=256),
    "small": DecoderConfig(hidden=128),
    "tiny": DecoderConfig(hidden=64, kind="simple"),
}
DECODER_PRESETS["tiny-kernel"] = DECODER_PRESETS["tiny"]  # the same network, other neighbourhoods


class CBatchNorm1d(nn.Module):
    """Batch norm whose scale and shift are predicted from a code: ``[B, F, T]`` given ``[B, D]``."""

    def __init__(self, c_dim: int, features: int) -> None:
        super().__init__()
        self.gamma = nn.Linear(c_dim, features)
        self.beta = nn.Linear(c_dim, features)
        self.bn = nn.BatchNorm1d(features, affine=False)
        nn.init.zeros_(self.gamma.weight)
        nn.init.ones_(self.gamma.bias)
        nn.init.zeros_(self.beta.weight)
        nn.init.zeros_(self.beta.bias)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        return self.bn(x) * self.gamma(c).unsqueeze(-1) + self.beta(c).unsqueeze(-1)


class _CResnetBlock(nn.Module):
    def __init__(self, c_dim: int, size: int) -> None:
        super().__init__()
        self.bn_0, self.bn_1 = CBatchNorm1d(c_dim, size), CBatchNorm1d(c_dim, size)
        self.fc_0, self.fc_1 = nn.Conv1d(size, size, 1), nn.Conv1d(size, size, 1)
        nn.init.zeros_(self.fc_1.weight)

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> torch.Tensor:
        dx = self.fc_1(torch.relu(self.bn_1(self.fc_0(torch.relu(self.bn_0(x, c))), c)))
        return x + dx


class _ResnetBlock(nn.Module):
    def __init__(self, size: int) -> None:
        super().__init__()
        self.fc_0, self.fc_1 = nn.Conv1d(size, size, 1), nn.Conv1d(size, size, 1)
        nn.init.zeros_(self.fc_1.weight)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x + self.fc_1(torch.relu(self.fc_0(torch.relu(x))))


class OccupancyDecoder(nn.Module):
    """``forward(queries [B, T, 3], q [B, C, 3]) -> logits [B, T]``, invariant to rotating both."""

    def __init__(self, c_dim: int, config: DecoderConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or DecoderConfig()
        h = cfg.hidden
        self.invariant = VNInvariant(c_dim, orthonormal=False, negative_slope=0.0)
        code_dim = 3 * c_dim
        self.fc_p = nn.Conv1d(c_dim + 1, h, 1)
        if cfg.kind == "cbn":
            self.blocks = nn.ModuleList(_CResnetBlock(code_dim, h) for _ in range(cfg.n_blocks))
            self.bn = CBatchNorm1d(code_dim, h)
        else:
            self.fc_c = nn.Linear(code_dim, h)
            self.blocks = nn.ModuleList(_ResnetBlock(h) for _ in range(cfg.n_blocks))
        self.fc_out = nn.Conv1d(h, 1, 1)

    def forward(self, queries: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        inner = torch.einsum("btv,bcv->bct", queries, q)  # [B, C, T] ⟨q_c, p⟩
        feat = torch.cat([inner, queries.norm(dim=-1).unsqueeze(1)], dim=1)  # [B, C+1, T]
        code = self.invariant(q.unsqueeze(-1))[0].flatten(1)  # [B, 3C] invariant shape code
        net = self.fc_p(feat)  # [B, H, T]
        if self.config.kind == "cbn":
            for block in self.blocks:
                net = block(net, code)
            net = torch.relu(self.bn(net, code))
        else:
            net = net + self.fc_c(code).unsqueeze(-1)
            for block in self.blocks:
                net = block(net)
            net = torch.relu(net)
        return self.fc_out(net).squeeze(1)  # [B, T]
