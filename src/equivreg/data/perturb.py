"""Perturbations for the paper's test conditions, composable and seeded.

A perturbation is any ``f(points [N, 3], rng) -> points [M, 3]``; :func:`compose` chains them. The
factories (:func:`noise`, :func:`subsample`, :func:`plane_crop`, :func:`outliers`) fix their
parameters. :func:`make_pair` builds a registration pair from a dense surface sample by the paper's
protocol (target = rotated source, angle uniform up to a maximum, random axis), and
:data:`CONDITIONS` names the conditions: the paper's tables (rotated copy, noise σ = 0.01,
densities 1024 vs 512, independent resampling) and two extra ones (RPM-Net's partial overlap,
:func:`partial_pair`; outliers). The paper's own partial overlap is :func:`adjacent_frames_pair`
(7-Scenes, supplement); :func:`virtual_view_pair` makes the same kind of pair from a mesh,
:func:`scan_to_model_pair` one virtual scan against the whole mesh, and :func:`fragment_pair` a pair
from a ground-truth pair of 3DMatch fragments.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from ..errors import InputError
from ..geometry import kabsch, random_rotation, uniform_rotation
from ..cloud import random_sample

__all__ = [
    "Perturbation",
    "RegistrationPair",
    "compose",
    "noise",
    "clipped_noise",
    "subsample",
    "plane_crop",
    "outliers",
    "rotation_by_protocol",
    "make_pair",
    "partial_pair",
    "aligned_pair",
    "fragment_pair",
    "virtual_view_pair",
    "scan_to_model_pair",
    "adjacent_frames_pair",
    "CONDITIONS",
]

Perturbation = Callable[[np.ndarray, np.random.Generator], np.ndarray]


@dataclass(frozen=True, eq=False)
class RegistrationPair:
    """``target ≈ source @ rotation.T + translation`` (for the points the two clouds share)."""

    source: np.ndarray  # [N1, 3]
    target: np.ndarray  # [N2, 3]
    rotation: np.ndarray  # [3, 3]
    translation: np.ndarray  # [3]
    condition: str = "custom"
    meta: dict = field(default_factory=dict)


def compose(*steps: Perturbation) -> Perturbation:
    """Apply ``steps`` left to right."""

    def run(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        for step in steps:
            points = step(points, rng)
        return points

    return run


def noise(sigma: float) -> Perturbation:
    """Isotropic Gaussian noise of standard deviation ``sigma`` on every point."""
    if sigma < 0:
        raise InputError(f"noise sigma must be >= 0, got {sigma}")
    return lambda p, rng: p + sigma * rng.normal(size=p.shape)


def clipped_noise(sigma: float, clip: float) -> Perturbation:
    """Gaussian noise of standard deviation ``sigma`` on every coordinate, clipped to ``±clip`` (RPM-Net's jitter)."""
    if sigma < 0 or clip < 0:
        raise InputError(f"noise sigma and clip must be >= 0, got {sigma}, {clip}")
    return lambda p, rng: p + np.clip(sigma * rng.normal(size=p.shape), -clip, clip)


def subsample(n: int) -> Perturbation:
    """``n`` points drawn without replacement (all of them if there are fewer)."""
    if n < 1:
        raise InputError(f"subsample needs n >= 1, got {n}")
    return lambda p, rng: random_sample(p, n, rng)


def plane_crop(keep: float) -> Perturbation:
    """Keep the fraction ``keep`` of points on one side of a plane with a random normal."""
    if not 0.0 < keep <= 1.0:
        raise InputError(f"plane_crop keep must lie in (0, 1], got {keep}")

    def crop(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        d = rng.normal(size=3)
        proj = p @ (d / np.linalg.norm(d))
        return p[proj <= np.quantile(proj, keep)]

    return crop


def outliers(fraction: float, margin: float = 0.1) -> Perturbation:
    """Add ``fraction · N`` points uniform in the bounding box grown by ``margin`` of its size."""
    if fraction < 0:
        raise InputError(f"outlier fraction must be >= 0, got {fraction}")

    def add(p: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        lo, hi = p.min(axis=0), p.max(axis=0)
        pad = margin * (hi - lo)
        extra = rng.uniform(lo - pad, hi + pad, size=(int(round(fraction * len(p))), 3))
        return np.concatenate([p, extra])

    return add


def rotation_by_protocol(max_angle_deg: float, rng: np.random.Generator) -> np.ndarray:
    """One rotation: random axis, angle uniform in ``[0, max_angle_deg]`` (the paper's protocol)."""
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    return random_rotation(1, max_angle_deg, generator=gen)[0].numpy()


def make_pair(
    surface: np.ndarray,
    rng: np.random.Generator,
    *,
    max_angle_deg: float = 180.0,
    n_source: int = 1024,
    n_target: int | None = None,
    same_points: bool = False,
    source_perturb: Perturbation | None = None,
    target_perturb: Perturbation | None = None,
    translation: float = 0.0,
    condition: str = "custom",
) -> RegistrationPair:
    """A pair from a dense surface sample ``[S, 3]``.

    ``same_points``: the target starts as the source's very points (a copy, permuted); otherwise the
    two draw disjoint subsets of ``surface`` (independent resampling). Then each side is perturbed,
    and the target is rotated by :func:`rotation_by_protocol` and shifted by a random vector of
    norm ``translation``.
    """
    n_target = n_source if n_target is None else n_target
    perm = rng.permutation(len(surface))
    if same_points:
        src = surface[perm[:n_source]]
        tgt = src[rng.permutation(len(src))]
    else:
        if n_source + n_target > len(surface):
            raise InputError(f"need {n_source + n_target} surface points for disjoint samples, have {len(surface)}")
        src, tgt = surface[perm[:n_source]], surface[perm[n_source : n_source + n_target]]
    if source_perturb is not None:
        src = source_perturb(src, rng)
    if target_perturb is not None:
        tgt = target_perturb(tgt, rng)
    R = rotation_by_protocol(max_angle_deg, rng)
    direction = rng.normal(size=3)
    t = translation * direction / np.linalg.norm(direction)
    return RegistrationPair(src, tgt @ R.T + t, R, t, condition)


#: RPM-Net's partial-overlap protocol (Yew & Lee 2020, ``--noise_type crop``: ``RandomCrop`` then
#: ``RandomJitter``; GeoTransformer's ModelNet benchmark reuses it): each cloud keeps 70 % of its
#: points, on one side of its own random plane, then gets Gaussian noise σ = 0.01 clipped at ±0.05.
PARTIAL_KEEP, PARTIAL_SIGMA, PARTIAL_CLIP = 0.7, 0.01, 0.05


def partial_pair(
    surface: np.ndarray, rng: np.random.Generator, max_angle_deg: float = 180.0, n: int = 1024, *,
    keep: float = PARTIAL_KEEP, sigma: float = PARTIAL_SIGMA, clip: float = PARTIAL_CLIP,
) -> RegistrationPair:
    """RPM-Net's partial pair with independent samples: source and target are disjoint ``n``-point
    samples of ``surface`` ``[S, 3]``, each cropped by its own random plane to ``keep`` of its points
    and jittered (:func:`clipped_noise`); the target is then rotated by the protocol.

    >>> s = np.random.default_rng(0).normal(size=(3000, 3))
    >>> pair = partial_pair(s, np.random.default_rng(1), 90.0)
    >>> pair.source.shape, pair.target.shape
    ((717, 3), (717, 3))
    """
    side = compose(plane_crop(keep), clipped_noise(sigma, clip))
    return make_pair(surface, rng, max_angle_deg=max_angle_deg, n_source=n, source_perturb=side, target_perturb=side, condition="partial")


def aligned_pair(
    source: np.ndarray, target: np.ndarray, rng: np.random.Generator, *, max_angle_deg: float = 180.0, n: int | None = 1024,
    condition: str = "custom",
) -> RegistrationPair:
    """Two clouds already in one frame (e.g. partial views aligned by ground truth), subsampled to
    ``n`` points each and related by a rotation of the protocol about their common centroid.

    The supplement's partial-overlap protocol: align with ground truth, then rotate apart so that
    the clouds differ by a rotation only. Both are first turned by one common pose, uniform on
    SO(3), so that nothing of the sensor's frame is left to recognise. ``meta["source_from_input"]``
    is that move ``[4, 4]``: it maps the input frame into the source frame (e.g. a mesh, for a clean
    surface of the source).
    """
    if n is not None:
        source, target = random_sample(source, n, rng), random_sample(target, n, rng)
    center = np.concatenate([source, target]).mean(axis=0)
    gen = torch.Generator().manual_seed(int(rng.integers(2**62)))
    pose = uniform_rotation(1, generator=gen)[0].numpy()  # common random frame
    src = (source - center) @ pose.T
    R = rotation_by_protocol(max_angle_deg, rng)
    tgt = (target - center) @ pose.T @ R.T
    frame = np.eye(4)
    frame[:3, :3], frame[:3, 3] = pose, -pose @ center
    return RegistrationPair(src, tgt, R, np.zeros(3), condition, {"source_from_input": frame})


#: Virtual scans of a unit-size mesh: the camera 2.5 units from the mesh's centre (the whole unit cube
#: in the scanner's 60° view) at 320 x 240 pixels, where every view of a ModelNet10 test mesh hit at
#: least 1233 points (median 4847; 59 meshes, 3 random views each), more than the 1024 a pair keeps;
#: at 160 x 120, 44 % of those views hit fewer.
SCAN_RADIUS, SCAN_RESOLUTION = 2.5, (320, 240)
#: A view with fewer hits has (nearly) missed the mesh.
MIN_SCAN_POINTS = 32


def _mesh_scans(
    mesh, eyes: np.ndarray, center: np.ndarray, rng: np.random.Generator, resolution: tuple[int, int], noise_sigma: float,
) -> list[np.ndarray]:
    """World-frame virtual depth scans ``[M, 3]`` of ``mesh`` from ``eyes`` ``[K, 3]``, looking at ``center``."""
    from .scanner import VirtualScanner

    scanner = VirtualScanner(mesh, width=resolution[0], height=resolution[1])
    views = [scanner.scan(eye, target=center, noise=noise_sigma, rng=rng) for eye in eyes]
    if min(len(v) for v in views) < MIN_SCAN_POINTS:
        raise InputError(f"a virtual view hit only {min(len(v) for v in views)} points: move the viewpoints closer")
    return views


def virtual_view_pair(
    mesh, rng: np.random.Generator, *, angle_deg: float = 60.0, max_angle_deg: float = 180.0, n: int = 1024,
    radius: float = SCAN_RADIUS, resolution: tuple[int, int] = SCAN_RESOLUTION, noise_sigma: float = 0.0,
) -> RegistrationPair:
    """Two virtual depth scans of ``mesh`` from viewpoints ``angle_deg`` apart (source, target), by
    :func:`aligned_pair`: a partial-overlap pair. ``meta``: ``view_angle_deg`` and ``source_from_input``
    (the mesh's frame into the source's)."""
    from .scanner import view_pair

    center = np.asarray(mesh.bounds).mean(axis=0)
    views = _mesh_scans(mesh, view_pair(radius, angle_deg, rng, center=center), center, rng, resolution, noise_sigma)
    pair = aligned_pair(views[0], views[1], rng, max_angle_deg=max_angle_deg, n=n, condition="virtual-views")
    return RegistrationPair(pair.source, pair.target, pair.rotation, pair.translation, pair.condition,
                            {**pair.meta, "view_angle_deg": angle_deg})


def scan_to_model_pair(
    mesh, rng: np.random.Generator, *, max_angle_deg: float = 180.0, n: int = 1024, radius: float = SCAN_RADIUS,
    resolution: tuple[int, int] = SCAN_RESOLUTION, noise_sigma: float = 0.0,
) -> RegistrationPair:
    """One virtual depth scan of ``mesh`` from a uniformly random viewpoint (source) against ``n`` points
    sampled uniformly on its whole surface (target), by :func:`aligned_pair`: frame-to-model alignment.
    ``meta["source_from_input"]``: the mesh's frame into the source's.

    >>> from equivreg.data.shapes import procedural_mesh
    >>> pair = scan_to_model_pair(procedural_mesh("mug"), np.random.default_rng(0), n=256)
    >>> pair.source.shape, pair.target.shape
    ((256, 3), (256, 3))
    """
    import trimesh

    from .scanner import viewpoints

    center = np.asarray(mesh.bounds).mean(axis=0)
    (scan,) = _mesh_scans(mesh, viewpoints(1, radius, rng, center=center), center, rng, resolution, noise_sigma)
    model = np.asarray(trimesh.sample.sample_surface(mesh, n, seed=rng)[0])  # a plain array, not trimesh's TrackedArray
    return aligned_pair(scan, model, rng, max_angle_deg=max_angle_deg, n=n, condition="scan-to-model")


def fragment_pair(
    scene, gt, rng: np.random.Generator, *, max_angle_deg: float = 180.0, n: int | None = 1024, condition: str = "3dmatch",
) -> RegistrationPair:
    """Fragments ``gt.j`` (source) and ``gt.i`` of a :class:`~equivreg.data.scans.ThreeDMatchScene`'s
    ground-truth pair ``gt`` (a :class:`~equivreg.data.scans.FragmentPair`), aligned by it, then
    :func:`aligned_pair` (the same draws of ``rng``: the same pair as sampling there); ``n``: points
    drawn from each fragment (``None``: all of them).

    ``meta``: ``fragments`` ``(i, j)``, ``information`` (``gt.info``'s ``[6, 6]`` matrix or ``None``) and
    ``source_from_fragment``, the ``[4, 4]`` map from fragment ``j``'s own coordinates into the pair's
    source frame, which turns an estimate back into the fragments' frames.
    """
    src, tgt = gt.apply(scene.fragment(gt.j)), scene.fragment(gt.i)
    if n is not None:  # else the whole fragments
        src, tgt = random_sample(src, n, rng), random_sample(tgt, n, rng)
    pair = aligned_pair(src, tgt, rng, max_angle_deg=max_angle_deg, n=None, condition=condition)
    fit = kabsch(torch.from_numpy(src), torch.from_numpy(pair.source))  # aligned_pair moved src rigidly, row by row
    frame = np.eye(4)
    frame[:3, :3], frame[:3, 3] = fit.rotation.numpy(), fit.translation.numpy()
    meta = {"fragments": (gt.i, gt.j), "information": gt.information, "source_from_fragment": frame @ gt.transform}
    return RegistrationPair(pair.source, pair.target, pair.rotation, pair.translation, condition, meta)


def adjacent_frames_pair(
    sequence, i: int, j: int, rng: np.random.Generator, *, max_angle_deg: float = 180.0, n: int = 1024, stride: int = 1,
) -> RegistrationPair:
    """Frames ``i`` and ``j`` of a :class:`~equivreg.data.scans.SevenScenesSequence`, aligned by their
    ground-truth poses (world frame), then rotated apart (the supplement's partial-overlap table)."""
    src = sequence.points(j, coords="world", stride=stride)
    tgt = sequence.points(i, coords="world", stride=stride)
    pair = aligned_pair(src, tgt, rng, max_angle_deg=max_angle_deg, n=n, condition="adjacent-frames")
    return RegistrationPair(pair.source, pair.target, pair.rotation, pair.translation, pair.condition, {"frames": (i, j)})


#: ``name -> f(surface, rng, max_angle_deg, n) -> RegistrationPair``: the paper's Tables 1-3
#: (``copy``, ``noise``, ``density``) and 7-Scenes resampling (``resample``), plus ``partial``
#: (RPM-Net's: :func:`partial_pair`) and ``outliers`` (10 % uniform outliers in the target).
CONDITIONS: dict[str, Callable[..., RegistrationPair]] = {
    "copy": lambda s, rng, a, n=1024: make_pair(s, rng, max_angle_deg=a, n_source=n, same_points=True, condition="copy"),
    "noise": lambda s, rng, a, n=1024: make_pair(
        s, rng, max_angle_deg=a, n_source=n, same_points=True, source_perturb=noise(0.01), target_perturb=noise(0.01), condition="noise"
    ),
    "density": lambda s, rng, a, n=1024: make_pair(s, rng, max_angle_deg=a, n_source=n, n_target=n // 2, condition="density"),
    "resample": lambda s, rng, a, n=1024: make_pair(s, rng, max_angle_deg=a, n_source=n, condition="resample"),
    "partial": partial_pair,
    "outliers": lambda s, rng, a, n=1024: make_pair(
        s, rng, max_angle_deg=a, n_source=n, same_points=True, target_perturb=outliers(0.1), condition="outliers"
    ),
}
