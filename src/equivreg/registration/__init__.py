"""Registration as composable stages, in the spirit of Open3D's ``registration_*`` calls.

Where each stage lives (:func:`register_many` runs them in this order, ``pipeline.py``):

================  ==========================================================================
``inputs``        what a user may pass (paths, arrays, tensors, Open3D, trimesh) -> validated clouds
``encode``        subsampling and batched encoding of the learned features ``Q``
``hypotheses``    global rotation hypotheses (features, principal frames, a search over SO(3))
``correspondence`` global poses from local descriptors (FPFH matches, a batched RANSAC)
``refine``        local refinement: a batched point-to-plane polish, ICP (small_gicp)
``scoring``       how well a pose fits; ranking; the runner-up (ambiguity)
``judge``         a learned judge of fit: which polished pose of a partial pair is right
``verification``  refine every hypothesis, rank, widen the search on a poor fit
``evaluation``    ``evaluate(source, target, T)``: Open3D's fitness and inlier RMSE
``result``        :class:`RegistrationResult` with typed :class:`Diagnostics`
``options``       :class:`RegistrationOptions` (frozen, validated; enums :class:`Align`, :class:`Refine`...)
``defaults``      every tuned constant, named once (provenance: ``docs/tuning.md``)
================  ==========================================================================

Each stage is usable alone, e.g. ``verify(source, target, rotations)`` on poses from elsewhere,
or ``evaluate(source, target, result.transformation)`` on any transform.
"""

from .._lazy import lazy_attributes
from . import defaults  # plain constants: importing them loads neither torch nor the stages

# The stages load on first use (PEP 562), so that the CLI can read ``defaults`` for its help text
# without importing torch.
_LAZY = {
    "Evaluation": ".evaluation", "evaluate": ".evaluation",
    "Hypotheses": ".hypotheses", "feature_signed_axes": ".hypotheses", "frame_rotations": ".hypotheses",
    "frames_spun": ".hypotheses", "pair_hypotheses": ".hypotheses", "search_rotations": ".hypotheses",
    "descriptor_poses": ".correspondence", "descriptor_matches": ".correspondence", "descriptor_proposal": ".correspondence",
    "fpfh": ".correspondence", "Matches": ".correspondence", "Proposal": ".correspondence", "Proposer": ".verification",
    "Cloud": ".inputs", "CloudLike": ".inputs", "as_cloud": ".inputs", "as_points": ".inputs",
    "Align": ".options", "Descriptors": ".options", "Features": ".options", "Judging": ".options", "Precision": ".options", "Refine": ".options", "RegistrationOptions": ".options", "Sampling": ".options",
    "register": ".pipeline", "register_many": ".pipeline",
    "icp": ".refine", "polish": ".refine", "refine_icp": ".refine",
    "Diagnostics": ".result", "RegistrationResult": ".result", "RunnerUp": ".result",
    "Judge": ".judge", "PairGeometry": ".judge", "pose_features": ".judge", "shipped_judge": ".judge",
    "Verified": ".scoring", "alignment_score": ".scoring", "rank": ".scoring", "select": ".scoring",
    "verify": ".verification",
}

__all__ = [
    "Align", "Cloud", "CloudLike", "Descriptors", "Diagnostics", "Evaluation", "Features", "Hypotheses", "Judge", "Judging", "Matches",
    "PairGeometry", "Precision", "Proposal", "Proposer", "Refine", "RegistrationOptions", "RegistrationResult", "RunnerUp", "Sampling",
    "Verified", "alignment_score", "as_cloud", "as_points", "defaults", "descriptor_matches", "descriptor_poses",
    "descriptor_proposal", "evaluate", "fpfh", "feature_signed_axes", "frame_rotations", "frames_spun", "icp", "polish",
    "pair_hypotheses", "pose_features", "rank", "refine_icp", "register", "register_many", "search_rotations", "select", "shipped_judge", "verify",
]

__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY)
