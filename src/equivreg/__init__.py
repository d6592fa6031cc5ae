"""equivreg: global, correspondence-free rotational registration of point clouds.

SO(3)-equivariant Vector Neuron features of each cloud are aligned in closed form (Horn/Kabsch),
so the error does not depend on how far apart the clouds start (Zhu, Ghaffari & Peng, CoRL 2021).

Typical use::

    import equivreg
    result = equivreg.register("source.ply", "target.ply")  # paths, arrays, tensors, Open3D clouds
    result.transformation  # [4, 4]: target ≈ source @ rotation.T + translation
    result.fitness, result.inlier_rmse  # Open3D's: overlap fraction and inlier RMS distance
    result.ambiguous  # another pose fits nearly as well (a symmetric shape)
"""

from .errors import CheckpointError, DegenerateInputError, EquivregError, InputError
from .io import read_points, write_ply
from .models import EquivRegModel, UntrainedModelWarning, available_weights, load_model
from .registration import CloudLike, RegistrationOptions, RegistrationResult, register, register_many

__version__ = "0.1.0"

__all__ = [
    "CloudLike",
    "DegenerateInputError",
    "EquivRegModel",
    "EquivregError",
    "CheckpointError",
    "InputError",
    "RegistrationOptions",
    "RegistrationResult",
    "UntrainedModelWarning",
    "available_weights",
    "load_model",
    "read_points",
    "register",
    "register_many",
    "write_ply",
]
