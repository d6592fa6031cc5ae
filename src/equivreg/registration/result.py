"""What registration returns: one result type with typed diagnostics (Open3D's fields included)."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch

from ..geometry import matrix_to_quaternion, relative_angle_deg
from . import defaults
from .options import Align, Refine
from .refine import poses

__all__ = ["RunnerUp", "Diagnostics", "RegistrationResult"]


@dataclass(frozen=True)
class RunnerUp:
    """The best-fitting pose at least :data:`~equivreg.registration.defaults.DISTINCT_DEG` from the kept one
    (where the learned judge chose, :attr:`Diagnostics.judged`: the one it scores highest)."""

    #: kept fit / its fit, in ``(0, 1]`` (slightly above 1 when point distances broke a tie; above 1
    #: where the judge kept a pose that fits worse): near 1, another pose fits as well (a symmetric shape)
    fit_ratio: float
    #: how far it lies from the kept rotation
    angle_deg: float
    #: where the judge was asked: its score of the kept pose minus this one's (near 0: it could not tell
    #: them apart; negative: it preferred this one, but not by ``JUDGE_OVERRIDE``)
    judge_margin: float | None = None


@dataclass(frozen=True)
class Diagnostics:
    """How a result was reached."""

    model: str
    points: tuple[int, int]  # points encoded, source and target
    votes: tuple[int, int]  # encodings averaged per cloud
    align: Align
    refine: Refine
    hypothesis: str  # which family the kept pose came from: "features", "axes", "search" or "descriptors"
    fit: float  # its score on the compared points (point-to-plane when refined, point distances otherwise; before the last ICP on every point)
    searched: bool  # whether more hypotheses than the first ones were compared (a poor fit widened, or align="search")
    #: ``None`` when no other distinct pose was refined to the end (the polish stops refining poses
    #: far worse than the best, ``PRUNE_RATIO``: those cannot fit nearly as well)
    runner_up: RunnerUp | None
    global_rotation: np.ndarray | None = None  # [3, 3] the kept hypothesis before refinement
    global_translation: np.ndarray | None = None  # [3]
    #: points of each cloud that ``fitness`` and ``inlier_rmse`` were measured on (``None``: ``points``)
    fit_points: tuple[int, int] | None = None
    #: whether ICP refined the kept pose on every point (up to ``ICP_POINTS``) last: ``refine="icp"``,
    #: or the default's finish where both inputs have more than ``FINISH_POINTS``
    icp_on_every_point: bool = False
    #: whether the pair's learned features were computed (:class:`~equivreg.registration.Features`;
    #: ``False``: the principal frames were well defined, the feature diagnostics of the result are ``None``)
    encoded: bool = True
    #: whether the learned judge of fit kept another pose than the best fit's (where the fit is poor,
    #: with ``judging="learned"``: :mod:`~equivreg.registration.judge`)
    judged: bool = False

    @property
    def surface_fit(self) -> bool:
        """Whether the fit speaks of the surfaces, not of the sampling: ICP ran on every point and the
        fit was measured on more than ``SURFACE_FIT_POINTS`` of each cloud (at 1024 points of a room the
        sampling's own residual sits near the threshold; calibrated on 4096-point samples of whole
        scans) — that is, both inputs have more points than that. The same clouds give the same answer
        whatever ``points`` is."""
        return self.icp_on_every_point and min(self.fit_points or self.points) > defaults.SURFACE_FIT_POINTS

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready."""
        return {
            "model": self.model, "points": list(self.points), "votes": list(self.votes), "align": self.align.value,
            "fit_points": list(self.fit_points or self.points), "icp_on_every_point": self.icp_on_every_point, "encoded": self.encoded,
            "judged": self.judged, "refine": self.refine.value, "hypothesis": self.hypothesis, "fit": self.fit, "searched": self.searched,
            "runner_up": None if self.runner_up is None else {"fit_ratio": self.runner_up.fit_ratio, "angle_deg": self.runner_up.angle_deg,
                                                              "judge_margin": self.runner_up.judge_margin},
        }


@dataclass(frozen=True)
class RegistrationResult:
    """The rigid transform that aligns ``source`` onto ``target``: ``target ≈ source @ rotation.T + translation``.

    Attributes:
        rotation: ``[3, 3]`` rotation ``R`` (column-vector form: ``target ≈ R·source + t``).
        translation: ``[3]``: from the refinement of the kept pose, or the centroids' offset after
            rotation (``refine="none"``; exact for fully overlapping clouds).
        fitness: Open3D's: the fraction of source points with a target point within ``inlier_threshold``
            after the transform (1 for full overlap; low means little overlap, or a wrong result),
            measured on ``DESCRIPTOR_POINTS`` points of each cloud (farthest-point samples, evenly spread,
            unless ``sampling="random"``; all of a smaller one), or on the ``points`` the poses were compared on where those are more (even
            spacing keeps the threshold meaningful); :func:`~equivreg.registration.evaluate` on the full clouds gives it for every point.
        inlier_rmse: RMS distance of those inliers (input units).
        inlier_threshold: the distance used (``INLIER_THRESHOLD`` point spacings of those target points).
        singular_values: ``[3]`` singular values of the feature cross-covariance, descending.
        feature_conditioning: ``(s₂ + s₃) / (2 s₁)`` of the features, in ``[0, 1]``: near 0 when they are
            (close to) rank 1 and the *feature* rotation is ill-determined. Not a confidence in the result.
        residual: ``‖Q_t − Q_s Rᵀ‖ / ‖Q_t‖`` for the returned ``R``: how well the two feature sets agree.
            These three are ``None`` where the features were not computed (:attr:`Diagnostics.encoded`;
            ``features="always"`` computes them for every pair).
        seconds: wall time per pair (for a batch: the batch's time divided by its pairs).
        diagnostics: how the result was reached (:class:`Diagnostics`).
        source, target: the clouds' labels (their paths, or the ``names`` given).
    """

    rotation: np.ndarray
    translation: np.ndarray
    fitness: float
    inlier_rmse: float
    inlier_threshold: float
    singular_values: np.ndarray | None
    feature_conditioning: float | None
    residual: float | None
    seconds: float
    diagnostics: Diagnostics
    source: str | None = None
    target: str | None = None

    @property
    def transformation(self) -> np.ndarray:
        """``[4, 4]`` homogeneous transform mapping source to target (Open3D's name)."""
        return poses(self.rotation[None], self.translation[None])[0]

    @property
    def transform(self) -> np.ndarray:
        """Deprecated name of :attr:`transformation` (before 0.2)."""
        warnings.warn("RegistrationResult.transform is now .transformation", DeprecationWarning, stacklevel=2)
        return self.transformation

    @property
    def confidence(self) -> float:
        """Deprecated: it measured the features' conditioning, not the result (:attr:`feature_conditioning`);
        whether to trust a result: :attr:`reliable`."""
        warnings.warn("RegistrationResult.confidence is now .feature_conditioning (what it measured); "
                      "whether to trust a result: .reliable", DeprecationWarning, stacklevel=2)
        return self.feature_conditioning

    @property
    def ambiguous(self) -> bool:
        """Another pose at least ``DISTINCT_DEG`` away fits nearly as well (runner-up fit ratio ≥
        ``AMBIGUOUS_RATIO``): the shape looks symmetric, and the rotation may be any of its symmetric poses.
        Where the learned judge chose: it scored another such pose within ``JUDGE_MARGIN`` of the kept one."""
        runner = self.diagnostics.runner_up
        if runner is not None and runner.judge_margin is not None:
            return runner.judge_margin < defaults.JUDGE_MARGIN
        return runner is not None and runner.fit_ratio >= defaults.AMBIGUOUS_RATIO

    @property
    def reliable(self) -> bool:
        """Whether the result passes the failure checks: not :attr:`ambiguous`, ``fitness`` at least
        ``RELIABLE_FITNESS`` and ``inlier_rmse`` at most ``RELIABLE_RMSE`` of ``inlier_threshold``
        (``RELIABLE_RMSE_SURFACE`` where ICP ran on every point and the fit was measured on more than
        ``SURFACE_FIT_POINTS`` of each cloud: :attr:`Diagnostics.surface_fit`; a right pose then fits tighter).
        ``False`` means: do not trust it without a look (``--plot``). How often it catches wrong
        results, per benchmark suite: ``docs/results.md`` (flag columns); the choice: ``docs/tuning.md``."""
        limit = defaults.RELIABLE_RMSE_SURFACE if self.diagnostics.surface_fit else defaults.RELIABLE_RMSE
        return not self.ambiguous and self.fitness >= defaults.RELIABLE_FITNESS and self.inlier_rmse <= limit * self.inlier_threshold

    @property
    def quaternion(self) -> np.ndarray:
        """``(w, x, y, z)`` unit quaternion of :attr:`rotation`, ``w >= 0``."""
        return matrix_to_quaternion(torch.from_numpy(self.rotation)).numpy()

    @property
    def angle_deg(self) -> float:
        """Magnitude of the rotation in degrees."""
        return float(relative_angle_deg(self.rotation, np.eye(3)))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map source-frame points ``[N, 3]`` into the target frame."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the CLI's ``--json`` record)."""
        diag = self.diagnostics.to_dict()
        return {
            "source": self.source,
            "target": self.target,
            "transformation": self.transformation.tolist(),
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
            "quaternion": self.quaternion.tolist(),
            "fitness": self.fitness,
            "inlier_rmse": self.inlier_rmse,
            "inlier_threshold": self.inlier_threshold,
            "feature_conditioning": self.feature_conditioning,
            "residual": self.residual,
            "singular_values": None if self.singular_values is None else self.singular_values.tolist(),
            "seconds": self.seconds,
            "hypothesis": diag["hypothesis"],
            "fit": diag["fit"],
            "runner_up": diag["runner_up"],
            "searched": diag["searched"],
            "ambiguous": self.ambiguous,
            "reliable": self.reliable,
            "points": diag["points"],
            "fit_points": diag["fit_points"],
            "icp_on_every_point": diag["icp_on_every_point"],
            "encoded": diag["encoded"],
            "judged": diag["judged"],
        }
