"""Encoder presets, the registration model and its weights."""

from .decoder import DECODER_PRESETS, DecoderConfig, OccupancyDecoder
from .encoder import ENCODER_PRESETS, EncoderConfig, VNResnetPointnet
from .local import LocalConfig, VNLocalDescriptor
from .model import (
    DEFAULT_WEIGHTS,
    WEIGHTS_DIR,
    EquivRegModel,
    UntrainedModelWarning,
    available_weights,
    load_checkpoint,
    load_model,
    save_checkpoint,
)

__all__ = [
    "DECODER_PRESETS",
    "DecoderConfig",
    "OccupancyDecoder",
    "ENCODER_PRESETS",
    "EncoderConfig",
    "VNResnetPointnet",
    "LocalConfig",
    "VNLocalDescriptor",
    "DEFAULT_WEIGHTS",
    "WEIGHTS_DIR",
    "EquivRegModel",
    "UntrainedModelWarning",
    "available_weights",
    "load_checkpoint",
    "load_model",
    "save_checkpoint",
]
