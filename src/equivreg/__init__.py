"""equivreg: global, correspondence-free rotational registration of point clouds.

SO(3)-equivariant Vector Neuron features of each cloud are aligned in closed form (Horn/Kabsch),
so the error does not depend on how far apart the clouds start (Zhu, Ghaffari & Peng, CoRL 2021).

Typical use::

    import equivreg
    result = equivreg.register("source.ply", "target.ply")  # paths, arrays, tensors, Open3D clouds
    result.rotation, result.translation  # target ≈ source @ rotation.T + translation
    result.confidence  # low for symmetric shapes: the rotation is then not unique
"""

from .errors import CheckpointError, DegenerateInputError, EquivregError, InputError
from .io import read_points, write_ply
from .models import EquivRegModel, UntrainedModelWarning, available_weights, load_model
from .registration import CloudLike, RegistrationResult, register, register_many

__version__ = "0.1.0"

__all__ = [
    "CloudLike",
    "DegenerateInputError",
    "EquivRegModel",
    "EquivregError",
    "CheckpointError",
    "InputError",
    "RegistrationResult",
    "UntrainedModelWarning",
    "available_weights",
    "load_model",
    "read_points",
    "register",
    "register_many",
    "write_ply",
]
