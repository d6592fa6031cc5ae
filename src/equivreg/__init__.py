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

from ._lazy import lazy_attributes
from .errors import CheckpointError, DegenerateInputError, EquivregError, InputError, InvalidPointsWarning, UntrainedModelWarning

__version__ = "0.1.0"

# The rest loads on first use (PEP 562), so that ``import equivreg`` and the CLI's ``--help`` stay
# fast and registering never imports training or data preparation.
_LAZY = {
    "read_points": ".io", "write_ply": ".io",
    "EquivRegModel": ".models", "available_weights": ".models", "load_model": ".models",
    "CloudLike": ".registration", "RegistrationOptions": ".registration", "RegistrationResult": ".registration",
    "register": ".registration", "register_many": ".registration",
}

__all__ = [
    "CheckpointError",
    "CloudLike",
    "DegenerateInputError",
    "EquivRegModel",
    "EquivregError",
    "InputError",
    "InvalidPointsWarning",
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

__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY)
