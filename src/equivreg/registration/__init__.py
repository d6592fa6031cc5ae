"""Registration as composable stages, in the spirit of Open3D's ``registration_*`` calls.

Where each stage lives (:func:`register_many` runs them in this order, ``pipeline.py``):

================  ==========================================================================
``inputs``        what a user may pass (paths, arrays, tensors, Open3D, trimesh) -> validated clouds
``encode``        subsampling and batched encoding of the learned features ``Q``
``hypotheses``    global rotation hypotheses (features, principal frames, a search over SO(3))
``refine``        local refinement: a batched point-to-plane polish, Open3D ICP
``scoring``       how well a pose fits; ranking; the runner-up (ambiguity)
``verification`` refine every hypothesis, rank, widen the search on a poor fit
``evaluation``    ``evaluate(source, target, T)``: Open3D's fitness and inlier RMSE
``result``        :class:`RegistrationResult` with typed :class:`Diagnostics`
``options``       :class:`RegistrationOptions` (frozen, validated; enums :class:`Align`, :class:`Refine`...)
``defaults``      every tuned constant, named once (provenance: ``docs/tuning.md``)
================  ==========================================================================

Each stage is usable alone, e.g. ``verify(source, target, rotations)`` on poses from elsewhere,
or ``evaluate(source, target, result.transformation)`` on any transform.
"""

from . import defaults
from .evaluation import Evaluation, evaluate
from .hypotheses import Hypotheses, feature_signed_axes, frame_rotations, pair_hypotheses, search_rotations
from .inputs import Cloud, CloudLike, as_cloud, as_points
from .options import Align, Precision, Refine, RegistrationOptions, Sampling
from .pipeline import register, register_many
from .refine import icp, polish, refine_icp
from .result import Diagnostics, RegistrationResult, RunnerUp
from .scoring import Verified, alignment_score, rank, select
from .verification import verify

__all__ = [
    "Align", "Cloud", "CloudLike", "Diagnostics", "Evaluation", "Hypotheses", "Precision", "Refine", "RegistrationOptions",
    "RegistrationResult", "RunnerUp", "Sampling", "Verified", "alignment_score", "as_cloud", "as_points", "defaults",
    "evaluate", "feature_signed_axes", "frame_rotations", "icp", "polish", "pair_hypotheses", "rank", "refine_icp", "register",
    "register_many", "search_rotations", "select", "verify",
]
