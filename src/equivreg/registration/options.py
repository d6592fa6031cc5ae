"""How to register: one frozen, validated options object (enums, not strings), shared by the API and the CLI."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from enum import Enum
from typing import Any

import numpy as np
import torch

from ..errors import InputError
from . import defaults

__all__ = ["Align", "Refine", "Sampling", "Precision", "Descriptors", "Features", "Judging", "RegistrationOptions"]


class Align(str, Enum):
    """Which global rotation hypotheses are formed."""

    #: the principal-frame rotations and (see :class:`Features`) the feature rotation, the best fit kept;
    #: descriptor poses too on a poor fit
    VERIFY = "verify"
    #: the paper's closed form alone: Kabsch on the learned features
    FEATURES = "features"
    #: the principal axes, their signs chosen by the features (closed form)
    AXES = "axes"
    #: VERIFY's hypotheses and 128 more spread over all rotations, always
    SEARCH = "search"


class Refine(str, Enum):
    """How the hypotheses are refined before they are compared."""

    #: a few point-to-plane steps of every hypothesis on up to ``points`` points; where both inputs have
    #: more than ``FINISH_POINTS``, the kept pose then refined by ICP on every point
    FAST = "fast"
    #: the polish, then ICP (small_gicp) on every point from the ``ICP_POSES`` (``DENSE_ICP_POSES`` where both inputs are dense) best distinct polished poses; the best refined one kept
    ICP = "icp"
    #: the closed-form hypotheses as they are, compared with the centroids aligned
    NONE = "none"


class Sampling(str, Enum):
    """How clouds larger than ``points`` are subsampled."""

    FPS = "fps"  # farthest-point: orientation-independent, rotated copies stay exact
    RANDOM = "random"  # seeded


class Precision(str, Enum):
    """The encoder's dtype (the alignment always runs in float64)."""

    AUTO = "auto"  # float32 for trained models, float64 for untrained ones (exact rotated copies)
    FLOAT32 = "float32"
    FLOAT64 = "float64"


class Descriptors(str, Enum):
    """Which local descriptors propose poses when the hypotheses fit poorly (a partial view)."""

    #: the model's learned per-point descriptors where it has trained ones, else FPFH
    AUTO = "auto"
    #: FPFH (Rusu et al. 2009, through Open3D) on the denser of the scored and the fit's samples
    FPFH = "fpfh"
    #: the model's learned per-point descriptors on the scored samples (:meth:`EquivRegModel.describe`)
    LEARNED = "learned"


class Features(str, Enum):
    """For which pairs the learned features are computed (the encoder: most of the default's time)."""

    #: the pairs whose hypotheses need them: every pair for ``align="features"`` and ``"axes"``; for
    #: ``"verify"`` and ``"search"`` the pairs whose principal frames are ill-defined (two variances
    #: within ``SPIN_GAP``: the frames are spun in 30° steps, and the feature rotation is the start
    #: nearest the answer). Elsewhere the feature rotation changed no answer (docs/tuning.md, ``Features``).
    AUTO = "auto"
    #: every pair: the feature rotation always among the hypotheses, the feature diagnostics always set
    ALWAYS = "always"


class Judging(str, Enum):
    """How the kept pose is chosen among the polished ones where even the best fits poorly (a partial view)."""

    #: the learned judge of fit (:mod:`~equivreg.registration.judge`, shipped ``weights/judge.npz``):
    #: distances both ways, the normals' agreement, the matched regions' coherence; its choice replaces
    #: the best fit's where it scores it ``JUDGE_OVERRIDE`` higher (not where proposals have support)
    LEARNED = "learned"
    #: the best point-to-plane fit, as where the fit is good
    FIT = "fit"


def _enum(kind: type[Enum], value: Any, field: str) -> Enum:
    if value is None and kind is Refine:
        return Refine.NONE
    try:
        return kind(value.value if isinstance(value, Enum) else value)
    except ValueError:
        choices = ", ".join(repr(m.value) for m in kind)
        raise InputError(f"{field} must be one of {choices}, got {value!r}") from None


def _integer(value: Any, field: str, low: int, high: int | None = None) -> int:
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low or (high is not None and value > high):
        raise InputError(f"{field} must be an integer >= {low}{'' if high is None else f' and <= {high}'}, got {value!r}")
    return int(value)


@dataclass(frozen=True)
class RegistrationOptions:
    """Everything :func:`~equivreg.registration.register_many` can be told, validated on creation.

    Strings are accepted for the enums (``align="search"``); a wrong value raises
    :class:`~equivreg.errors.InputError` naming the field and its choices.

    >>> RegistrationOptions(align="search").align is Align.SEARCH
    True
    >>> RegistrationOptions(refine=None).refine is Refine.NONE
    True
    """

    #: clouds with more points are subsampled to this many (``None``: every point, up to
    #: :data:`~equivreg.registration.defaults.MAX_ENCODED_POINTS`)
    points: int | None = defaults.POINTS
    sampling: Sampling = Sampling.FPS
    precision: Precision = Precision.AUTO
    #: clouds per forward pass of the encoder
    batch_size: int = defaults.BATCH_SIZE
    #: seeds random subsampling, mesh surface sampling and ball neighbourhoods
    seed: int = 0
    #: where the encoder runs (``"cpu"``, ``"cuda"``, ``"cuda:1"``)
    device: str | torch.device = "cpu"
    refine: Refine = Refine.FAST
    #: encode clouds larger than ``points`` this many times and average the features
    votes: int = 1
    #: subsample both clouds of a pair to one count (the smaller one's, at most ``points``)
    match_points: bool = True
    align: Align = Align.VERIFY
    #: run the encoder through ``torch.compile`` (inductor; needs a C++ compiler): the encoder alone
    #: 1.4-1.7x faster, batches of 1024-point pairs 1.05-1.2x, after a one-off compilation per
    #: process and batch shape (~35 s on a machine's first use, ~4-8 s from its on-disk cache):
    #: for batches of many pairs (docs/benchmarks.md, *torch.compile at inference*)
    compile: bool = False
    descriptors: Descriptors = Descriptors.AUTO
    features: Features = Features.AUTO
    judging: Judging = Judging.LEARNED

    def __post_init__(self) -> None:
        for name, kind in (("align", Align), ("refine", Refine), ("sampling", Sampling), ("precision", Precision),
                           ("descriptors", Descriptors), ("features", Features), ("judging", Judging)):
            object.__setattr__(self, name, _enum(kind, getattr(self, name), name))
        if self.points is not None:
            object.__setattr__(self, "points", _integer(self.points, "points", 1))
        for name, low, high in (("batch_size", 1, None), ("seed", 0, defaults.MAX_SEED), ("votes", 1, None)):
            object.__setattr__(self, name, _integer(getattr(self, name), name, low, high))
        for name in ("match_points", "compile"):
            if not isinstance(getattr(self, name), (bool, np.bool_)):
                raise InputError(f"{name} must be True or False, got {getattr(self, name)!r}")
        try:
            device = torch.device(self.device)
        except (RuntimeError, TypeError):
            raise InputError(f"device {self.device!r} is not a torch device (e.g. 'cpu', 'cuda', 'cuda:1')") from None
        if device.type == "cuda" and not torch.cuda.is_available():
            raise InputError(f"device {self.device!r}: CUDA is not available on this machine (torch {torch.__version__}); use 'cpu'")
        object.__setattr__(self, "device", device)

    def replace(self, **changes: Any) -> RegistrationOptions:
        """A copy with ``changes``; an unknown name raises :class:`~equivreg.errors.InputError`."""
        unknown = set(changes) - {f.name for f in dataclasses.fields(self)}
        if unknown:
            known = ", ".join(f.name for f in dataclasses.fields(self))
            raise InputError(f"unknown registration option(s) {', '.join(sorted(unknown))}; known: {known}")
        return dataclasses.replace(self, **changes)
