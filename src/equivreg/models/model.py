"""The registration model (encode both clouds, align the features in closed form) and its checkpoints."""

from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import torch
from torch import nn

from .._files import atomic_write
from ..errors import CheckpointError, UntrainedModelWarning
from ..geometry import Alignment, kabsch
from .decoder import DecoderConfig, OccupancyDecoder
from .encoder import ENCODER_PRESETS, EncoderConfig, VNResnetPointnet
from .local import LocalConfig, VNLocalDescriptor

__all__ = [
    "EquivRegModel",
    "UntrainedModelWarning",
    "save_checkpoint",
    "load_checkpoint",
    "load_weights",
    "check_finite_weights",
    "load_model",
    "available_weights",
    "WEIGHTS_DIR",
    "DEFAULT_WEIGHTS",
]

CHECKPOINT_FORMAT = "equivreg-model"
CHECKPOINT_VERSION = 1
WEIGHTS_DIR = Path(__file__).resolve().parent.parent / "weights"
#: The model ``register`` and ``demo`` use when no weights are named: the shipped ``small`` weights,
#: else the shipped ``tiny`` ones, or, where none ship, the seeded initialisation of ``small``.
DEFAULT_WEIGHTS = next((n for n in ("small", "tiny") if (WEIGHTS_DIR / f"{n}.pt").is_file()), "init:small")
INIT_SEED = 0


class EquivRegModel(nn.Module):
    """Encoder plus closed-form feature alignment, and (for training) an occupancy decoder; optionally
    a per-point descriptor network for matching partial views.

    ``encode(points [B, N, 3]) -> Q [B, C, 3]``; ``align(Q_src, Q_tgt)`` solves the orthogonal
    Procrustes problem ``Q_tgt ≈ Q_src Rᵀ`` (Horn/Kabsch on the ``C`` feature rows, float64);
    ``occupancy_logits(queries [B, T, 3], Q) -> [B, T]``; ``describe(points [B, N, 3]) -> [B, N, D]``
    (with ``local``).
    """

    def __init__(
        self, encoder: EncoderConfig | None = None, decoder: DecoderConfig | None = None, *, local: LocalConfig | None = None,
        name: str = "custom", trained: bool = False
    ) -> None:
        super().__init__()
        self.encoder = VNResnetPointnet(encoder)
        self.decoder = OccupancyDecoder(self.encoder.config.c_dim, decoder) if decoder is not None else None
        self.local = VNLocalDescriptor(local) if local is not None else None
        self.name = name
        self.trained = trained

    @property
    def encoder_config(self) -> EncoderConfig:
        return self.encoder.config

    @property
    def decoder_config(self) -> DecoderConfig | None:
        return None if self.decoder is None else self.decoder.config

    @property
    def local_config(self) -> LocalConfig | None:
        return None if self.local is None else self.local.config

    def encode(self, points: torch.Tensor) -> torch.Tensor:
        return self.encoder(points)

    def describe(self, points: torch.Tensor) -> torch.Tensor:
        """Unit per-point descriptors ``[B, N, D]`` of clouds ``[B, N, 3]`` (both of a pair at one scale)."""
        if self.local is None:
            raise ValueError(f"model {self.name!r} has no local descriptor network")
        return self.local(points)

    def occupancy_logits(self, queries: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
        if self.decoder is None:
            raise ValueError(f"model {self.name!r} has no occupancy decoder")
        return self.decoder(queries, q)

    @staticmethod
    def align(q_source: torch.Tensor, q_target: torch.Tensor) -> Alignment:
        """Rotation ``R`` with ``q_target ≈ q_source @ R.T``; its singular values measure conditioning."""
        return kabsch(q_source, q_target, center=False)

    def forward(self, source: torch.Tensor, target: torch.Tensor) -> Alignment:
        return self.align(self.encode(source), self.encode(target))


def save_checkpoint(model: EquivRegModel, path: str | os.PathLike[str], **extra: Any) -> None:
    """Write ``model`` (config + weights + ``extra`` metadata) atomically: a crash leaves the old file."""
    payload = {
        "format": CHECKPOINT_FORMAT,
        "version": CHECKPOINT_VERSION,
        "encoder": model.encoder_config.to_dict(),
        "decoder": None if model.decoder_config is None else model.decoder_config.to_dict(),
        "local": None if model.local_config is None else model.local_config.to_dict(),
        "name": model.name,
        "trained": model.trained,
        "state_dict": model.state_dict(),
        **extra,
    }
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as f:
        torch.save(payload, f)


def check_finite_weights(model: nn.Module, path: str | os.PathLike[str]) -> None:
    """Refuse (:class:`CheckpointError`) weights loaded from ``path`` that hold NaN or Inf (a diverged run)."""
    for name, tensor in model.state_dict().items():
        if tensor.is_floating_point() and not bool(torch.isfinite(tensor).all()):
            raise CheckpointError(f"{path}: weight {name} holds NaN or Inf values: use an earlier checkpoint")


def load_weights(model: EquivRegModel, state: Any, path: str | os.PathLike[str]) -> None:
    """``model.load_state_dict(state)``, or one :class:`CheckpointError` line that says what differs."""
    if not isinstance(state, dict):
        raise CheckpointError(f"{path}: incompatible checkpoint (no weights in it)")
    own = model.state_dict()
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    shapes = [k for k in own if k in state and getattr(state[k], "shape", None) != own[k].shape]
    if missing or unexpected or shapes:
        parts = [f"{len(v)} {what} (first: {v[0]})" for v, what in ((missing, "weights missing"), (unexpected, "unknown weights"),
                                                                    (shapes, "weights of another shape")) if v]
        raise CheckpointError(f"{path}: incompatible checkpoint for its {model.encoder_config} model: {'; '.join(parts)}")
    try:
        model.load_state_dict(state)
    except (RuntimeError, TypeError) as exc:
        raise CheckpointError(f"{path}: incompatible checkpoint ({exc})".replace("\n", " ")) from None


def load_checkpoint(path: str | os.PathLike[str]) -> EquivRegModel:
    """Load a checkpoint written by :func:`save_checkpoint` (``weights_only``: it cannot run code)."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such weights file")
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt or foreign files
        raise CheckpointError(f"{path}: not a readable checkpoint ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    if not isinstance(payload, dict) or payload.get("format") != CHECKPOINT_FORMAT:
        raise CheckpointError(f"{path}: not an equivreg checkpoint")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise CheckpointError(f"{path}: checkpoint version {payload.get('version')} is not supported (expected {CHECKPOINT_VERSION})")
    try:
        decoder, local = payload.get("decoder"), payload.get("local")
        model = EquivRegModel(
            EncoderConfig.from_dict(payload["encoder"]),
            None if decoder is None else DecoderConfig.from_dict(decoder),
            local=None if local is None else LocalConfig.from_dict(local),
            name=str(payload.get("name", path.stem)),
            trained=bool(payload.get("trained", True)),
        )
    except (KeyError, TypeError, ValueError) as exc:
        raise CheckpointError(f"{path}: incompatible checkpoint (its model settings: {exc})".splitlines()[0]) from None
    load_weights(model, payload.get("state_dict"), path)
    check_finite_weights(model, path)
    return model.eval()


def available_weights() -> list[str]:
    """Names that :func:`load_model` accepts besides file paths."""
    shipped = sorted(p.stem for p in WEIGHTS_DIR.glob("*.pt"))
    return ["default", *shipped, *(f"init:{name}" for name in ENCODER_PRESETS)]


def load_model(weights: str | os.PathLike[str] | None = None) -> EquivRegModel:
    """A ready model in eval mode, by name or path.

    * ``None`` / ``"default"``: the default model (:data:`DEFAULT_WEIGHTS`);
    * a shipped name (a ``weights/<name>.pt`` file of the package);
    * ``"init:<preset>"``: the deterministic seeded initialisation of an encoder preset
      (``paper``, ``paper-c342``, ``small``, ``tiny``) and of a local descriptor network
      (:class:`~equivreg.models.LocalConfig`): untrained, exact for rotated copies only;
    * a path to a checkpoint file.

    Untrained models emit :class:`UntrainedModelWarning`.
    """
    name = DEFAULT_WEIGHTS if weights in (None, "default") else os.fspath(weights)
    if name.startswith("init:"):
        preset = name[len("init:") :]
        if preset not in ENCODER_PRESETS:
            raise CheckpointError(f"unknown preset {preset!r}: choose from {', '.join(ENCODER_PRESETS)}")
        with torch.random.fork_rng(devices=[]):
            torch.manual_seed(INIT_SEED)
            model = EquivRegModel(ENCODER_PRESETS[preset], local=LocalConfig(), name=name, trained=False)
    elif (WEIGHTS_DIR / f"{name}.pt").is_file():
        model = load_checkpoint(WEIGHTS_DIR / f"{name}.pt")
    elif Path(name).suffix or os.sep in name or Path(name).exists():
        model = load_checkpoint(name)
    else:
        raise CheckpointError(f"unknown weights {name!r}: use a file path or one of {', '.join(available_weights())}")
    if not model.trained:
        warnings.warn(
            f"model {model.name!r} is an untrained seeded initialisation: exact for rotated copies of the same "
            "points only, not for noisy or resampled clouds (trained weights ship with a later release)",
            UntrainedModelWarning,
            stacklevel=2,
        )
    return model.eval()
