"""Training: configs, losses and the two-stage (plus fine-tuning) trainer."""

from .config import DataConfig, StageConfig, TrainConfig, ValConfig, load_config
from .losses import conditioning_loss, consistency_loss, descriptor_loss, occupancy_iou, occupancy_loss, registration_loss, turn_loss
from .trainer import Trainer, train

__all__ = [
    "DataConfig",
    "StageConfig",
    "TrainConfig",
    "ValConfig",
    "load_config",
    "occupancy_iou",
    "occupancy_loss",
    "conditioning_loss",
    "consistency_loss",
    "registration_loss",
    "turn_loss",
    "descriptor_loss",
    "Trainer",
    "train",
]
