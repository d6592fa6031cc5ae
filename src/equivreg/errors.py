"""Exceptions raised at equivreg's public boundary; each message names the input and the problem."""

from __future__ import annotations

__all__ = ["EquivregError", "InputError", "DegenerateInputError", "CheckpointError", "InvalidPointsWarning", "UntrainedModelWarning"]


class EquivregError(Exception):
    """Base class of every error equivreg raises on purpose."""


class InputError(EquivregError, ValueError):
    """A point cloud, file or argument that cannot be used as given."""


class DegenerateInputError(InputError):
    """The input does not determine a unique rotation (rank < 2: collinear or coincident points)."""


class CheckpointError(EquivregError):
    """A weights file that is missing, corrupt or made for an incompatible model."""


class InvalidPointsWarning(UserWarning):
    """Points with NaN or Inf coordinates were dropped while reading a file (organised depth-camera clouds hold them)."""


class UntrainedModelWarning(UserWarning):
    """The model in use has not been trained: it is exact for rotated copies only."""
