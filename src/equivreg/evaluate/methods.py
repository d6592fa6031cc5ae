"""Registration methods compared on identical pairs: equivreg and the classical baselines (Open3D).

Every method maps ``(source [N, 3], target [M, 3])`` to a 4x4 transform with target ≈ T·source.
Parameters of the classical methods (but ``fpfh-ransac-5cm+icp``) are set once from the target's point spacing ``d̄``
(:func:`~equivreg.cloud.point_spacing`), so one setting fits ModelNet shapes and metric scans alike
(tuned once on ModelNet40 noisy copies at 180°, then frozen); FPFH matching sees at most
``DESCRIPTOR_POINTS`` of each cloud (farthest-point sampled), as ``register``'s descriptor poses do:

==================  ==========================================================================
``icp``             point-to-point ICP from the identity, threshold 0.5 × the cloud's RMS radius
``icp-plane``       point-to-plane ICP from the identity, same threshold, normals radius 4 d̄
``fpfh-ransac``     FPFH (normals radius 4 d̄, feature radius 10 d̄, 100 neighbours), RANSAC on
                    mutual feature matches, 3-point samples, inlier distance 3 d̄, edge-length
                    and distance checkers, 100 000 iterations, confidence 0.999
``fgr``             Fast Global Registration on the same FPFH features, maximum correspondence
                    distance 3 d̄
``fpfh-ransac+icp`` ``fpfh-ransac`` refined by point-to-plane ICP (threshold 3 d̄)
``fpfh-ransac-5cm+icp`` the field's 3DMatch pipeline in metres (scans only): Open3D's tutorial
                    settings on a 5 cm voxel grid, then point-to-plane ICP on every point
``pca``             principal axes of both clouds, signs fixed by the third moment along each axis
``equivreg``        ``register``'s default (batched, one forward pass per point count): the feature
                    alignment and the principal-frame hypotheses, each polished by 5 point-to-plane
                    steps on up to 1024 points of each cloud, the best fit kept (and the
                    FPFH-RANSAC poses too where that fit is poor)
``equivreg+icp``    ``register(refine="icp")``: ``equivreg``'s 4 best distinct polished poses refined
                    by point-to-plane ICP (small_gicp) on every point, up to 12k (threshold 3 d̄), the best kept
``equivreg(verify)`` the same hypotheses unrefined, the best point-distance fit kept (closed form)
``equivreg(search)`` ``register(align="search")``: ``equivreg`` with 128 more hypotheses spread over
                    all rotations (polished the same way)
``equivreg(features)`` the paper's closed form alone: Kabsch on the learned features
``equivreg(axes)``  principal axes, their signs chosen by the learned features (closed form)
==================  ==========================================================================
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from ..cloud import open3d_cloud, point_spacing, principal_frames
from ..registration import defaults
from ..registration.correspondence import fpfh

__all__ = ["Method", "METHODS", "DEFAULT_METHODS", "Estimates", "run_method"]

Pair = tuple[np.ndarray, np.ndarray]


class Estimates(NamedTuple):
    """A method's answers: 4x4 transforms, and (equivreg only) whether each passed its failure checks."""

    transforms: list[np.ndarray]
    reliable: list[bool] | None = None


@dataclass(frozen=True)
class Method:
    name: str
    run: Callable[[Sequence[Pair], dict], list[np.ndarray] | Estimates]  # pairs, options -> 4x4 transforms
    batched: bool = False


def _rms(points: np.ndarray) -> float:
    return float(np.sqrt(((points - points.mean(axis=0)) ** 2).sum(axis=1).mean()))


def _per_pair(fn: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Callable[[Sequence[Pair], dict], list[np.ndarray]]:
    return lambda pairs, opts: [fn(s, t) for s, t in pairs]


def open3d_icp(source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None, *, method: str = "point-to-plane",
               threshold: float | None = None, max_iterations: int = defaults.ICP_MAX_ITERATIONS) -> np.ndarray:
    """Open3D's ICP from ``init`` (4x4, default identity), threshold ``ICP_THRESHOLD`` d̄ unless given: the baselines' ICP."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    d = point_spacing(target)
    thr = defaults.ICP_THRESHOLD * d if threshold is None else threshold
    est = reg.TransformationEstimationPointToPlane() if method == "point-to-plane" else reg.TransformationEstimationPointToPoint()
    src, tgt = open3d_cloud(source, d), open3d_cloud(target, d, normals=method == "point-to-plane")
    start = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    return np.asarray(reg.registration_icp(src, tgt, thr, start, est, reg.ICPConvergenceCriteria(max_iteration=max_iterations)).transformation)


def _icp_from_identity(method: str) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    return lambda s, t: open3d_icp(s, t, None, method=method, threshold=0.5 * _rms(t), max_iterations=100)


def _fpfh(points: np.ndarray, d: float):
    """An Open3D cloud with normals and its FPFH feature (the parameters of ``register``'s descriptor poses)."""
    import open3d as o3d

    pc = open3d_cloud(points, d, normals=True)
    feat = o3d.pipelines.registration.Feature()
    feat.data = np.ascontiguousarray(fpfh(points, d, np.asarray(pc.normals)).T)
    return pc, feat


def _described(points: np.ndarray) -> np.ndarray:
    """Up to ``DESCRIPTOR_POINTS`` of a cloud, farthest-point sampled: the density ``register``
    matches descriptors at (whole 3DMatch fragments: ~20k points, 4096 kept)."""
    from ..registration.encode import described_on
    from ..registration.inputs import Cloud
    from ..registration.options import Sampling

    return described_on(Cloud(points, None), Sampling.FPS, 0).points


def fpfh_ransac(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    source, target = _described(source), _described(target)
    d = point_spacing(target)
    (ps, fs), (pt, ft) = _fpfh(source, d), _fpfh(target, d)
    result = reg.registration_ransac_based_on_feature_matching(
        ps, pt, fs, ft, True, 3.0 * d, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(3.0 * d)],
        reg.RANSACConvergenceCriteria(100_000, 0.999),
    )
    return np.asarray(result.transformation)


#: Open3D's global-registration tutorial and 3DMatch settings, in metres (scans only): a 5 cm voxel
#: grid, normals within 2 voxels (30 neighbours), FPFH within 5 (100), RANSAC inliers within 1.5.
VOXEL_M = 0.05


def fpfh_ransac_5cm_icp(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    """FPFH-RANSAC as the field runs it on 3DMatch (:data:`VOXEL_M`), then point-to-plane ICP on every
    point within 0.4 voxels (the tutorial's refinement)."""
    import open3d as o3d

    reg, kd = o3d.pipelines.registration, o3d.geometry.KDTreeSearchParamHybrid

    def prepared(points: np.ndarray):  # noqa: ANN202
        pc = open3d_cloud(points).voxel_down_sample(VOXEL_M)
        pc.estimate_normals(kd(radius=2 * VOXEL_M, max_nn=30))
        return pc, reg.compute_fpfh_feature(pc, kd(radius=5 * VOXEL_M, max_nn=100))

    (ps, fs), (pt, ft), near = prepared(source), prepared(target), 1.5 * VOXEL_M
    coarse = reg.registration_ransac_based_on_feature_matching(
        ps, pt, fs, ft, True, near, reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(near)],
        reg.RANSACConvergenceCriteria(100_000, 0.999),
    ).transformation
    full_s, full_t = open3d_cloud(source), open3d_cloud(target)
    full_t.estimate_normals(kd(radius=2 * VOXEL_M, max_nn=30))
    return np.asarray(reg.registration_icp(full_s, full_t, 0.4 * VOXEL_M, coarse, reg.TransformationEstimationPointToPlane()).transformation)


def fgr(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    import open3d as o3d

    reg = o3d.pipelines.registration
    d = point_spacing(target)
    (ps, fs), (pt, ft) = _fpfh(source, d), _fpfh(target, d)
    result = reg.registration_fgr_based_on_feature_matching(ps, pt, fs, ft, reg.FastGlobalRegistrationOption(maximum_correspondence_distance=3.0 * d))
    return np.asarray(result.transformation)


def _principal_frame(points: np.ndarray) -> np.ndarray:
    """Columns: principal axes, each signed so that the third moment along it is positive."""
    c = points - points.mean(axis=0)
    axes = principal_frames(points)[1]  # descending variance
    for i in range(2):
        if ((c @ axes[:, i]) ** 3).sum() < 0:
            axes[:, i] *= -1
    axes[:, 2] = np.cross(axes[:, 0], axes[:, 1])
    return axes


def pca(source: np.ndarray, target: np.ndarray) -> np.ndarray:
    R = _principal_frame(target) @ _principal_frame(source).T
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, target.mean(axis=0) - R @ source.mean(axis=0)
    return T


def _equivreg(pairs: Sequence[Pair], opts: dict) -> Estimates:
    from ..registration import register_many

    options = {k: v for k, v in opts.items() if k != "model"}  # any RegistrationOptions field (a variant's)
    results = register_many(list(pairs), model=opts.get("model"), **options)
    return Estimates([r.transformation for r in results], [r.reliable for r in results])


def _equivreg_icp(pairs: Sequence[Pair], opts: dict) -> Estimates:
    return _equivreg(pairs, opts | {"refine": "icp"})


def _then_icp(fn: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> Callable[[np.ndarray, np.ndarray], np.ndarray]:
    return lambda s, t: open3d_icp(s, t, fn(s, t))


METHODS: dict[str, Method] = {
    "equivreg": Method("equivreg", _equivreg, batched=True),
    "equivreg+icp": Method("equivreg+icp", _equivreg_icp, batched=True),
    "icp": Method("icp", _per_pair(_icp_from_identity("point-to-point"))),
    "icp-plane": Method("icp-plane", _per_pair(_icp_from_identity("point-to-plane"))),
    "fpfh-ransac": Method("fpfh-ransac", _per_pair(fpfh_ransac)),
    "fgr": Method("fgr", _per_pair(fgr)),
    "fpfh-ransac+icp": Method("fpfh-ransac+icp", _per_pair(_then_icp(fpfh_ransac))),
    "fpfh-ransac-5cm+icp": Method("fpfh-ransac-5cm+icp", _per_pair(fpfh_ransac_5cm_icp)),
    "pca": Method("pca", _per_pair(pca)),
}
DEFAULT_METHODS = ("equivreg", "equivreg+icp", "equivreg(verify)", "equivreg(features)", "equivreg(axes)", "icp", "icp-plane", "fpfh-ransac", "fgr", "fpfh-ransac+icp", "pca")


def run_method(name: str, pairs: Sequence[Pair], opts: dict) -> tuple[Estimates, float]:
    """The estimates for every pair, and the wall time per pair."""
    import open3d as o3d

    o3d.utility.random.seed(opts.get("seed", 0))  # RANSAC is randomised: the same draw every run
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)  # no stray warnings in the tables
    start = time.perf_counter()
    out = METHODS[name].run(pairs, opts)
    seconds = (time.perf_counter() - start) / max(1, len(pairs))
    return (out if isinstance(out, Estimates) else Estimates(list(out))), seconds
