"""``register``: the public registration path (inputs → validated clouds → encoder → Horn → result)."""

from __future__ import annotations

import dataclasses
import os
import time
from collections import defaultdict
from concurrent.futures import ThreadPoolExecutor
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any, Literal, Union

import numpy as np
import torch
from tqdm import tqdm

from . import hypotheses
from .data.sampling import farthest_point_sample, normalize_cloud, random_sample
from .errors import InputError
from .geometry import check_cloud_rank, matrix_to_quaternion
from .io import read_points
from .models import EquivRegModel, load_model

__all__ = ["CloudLike", "RegistrationResult", "register", "register_many", "as_points", "MAX_ENCODED_POINTS", "MAX_COORDINATE"]

#: Anything ``register`` accepts as a cloud: a path, an ``[N, 3]`` array or tensor, an Open3D PointCloud.
CloudLike = Union[str, "os.PathLike[str]", np.ndarray, torch.Tensor, Any]

@dataclass(frozen=True)
class RegistrationResult:
    """The rigid transform that aligns ``source`` onto ``target``: ``target ≈ source @ rotation.T + translation``.

    Attributes:
        rotation: ``[3, 3]`` rotation ``R`` (column-vector form: ``target ≈ R·source + t``).
        translation: ``[3]``: from the refinement of the kept pose (``refine="fast"``, ``"icp"``), or
            the centroids' offset after rotation (``refine="none"``: the method itself is rotation-only;
            for fully overlapping clouds this completes SE(3)).
        singular_values: ``[3]`` singular values of the feature cross-covariance, descending.
        confidence: ``(s₂ + s₃) / (2 s₁)`` in ``[0, 1]`` of the features: near 0 when they are (close
            to) rank 1, i.e. the shape is symmetric or the features degenerate, and the *feature*
            rotation is ill-determined (a kept ``axes`` hypothesis does not depend on it).
        residual: ``‖Q_t − Q_s Rᵀ‖ / ‖Q_t‖`` for the returned ``R``: how well the two feature sets agree.
        seconds: wall time per pair (for a batch: the batch's time divided by its pairs).
    """

    rotation: np.ndarray
    translation: np.ndarray
    singular_values: np.ndarray
    confidence: float
    residual: float
    seconds: float
    source: str | None = None
    target: str | None = None
    diagnostics: dict[str, Any] = field(default_factory=dict)

    @property
    def transform(self) -> np.ndarray:
        """``[4, 4]`` homogeneous transform mapping source to target."""
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = self.rotation, self.translation
        return T

    @property
    def ambiguous(self) -> bool:
        """Another pose at least :data:`~equivreg.hypotheses.DISTINCT_DEG` away fits nearly as well
        (``runner_up`` fit ratio ≥ :data:`~equivreg.hypotheses.AMBIGUOUS_RATIO`): the shape looks
        symmetric, and the rotation may be any of its symmetric poses."""
        runner = self.diagnostics.get("runner_up")
        return runner is not None and runner["fit_ratio"] >= hypotheses.AMBIGUOUS_RATIO

    @property
    def quaternion(self) -> np.ndarray:
        """``(w, x, y, z)`` unit quaternion of :attr:`rotation`, ``w >= 0``."""
        return matrix_to_quaternion(torch.from_numpy(self.rotation)).numpy()

    @property
    def angle_deg(self) -> float:
        """Magnitude of the rotation in degrees."""
        return float(np.degrees(2.0 * np.arctan2(np.linalg.norm(self.quaternion[1:]), abs(self.quaternion[0]))))

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map source-frame points ``[N, 3]`` into the target frame."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T + self.translation

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready dict (the CLI's ``--json`` record)."""
        return {
            "source": self.source,
            "target": self.target,
            "rotation": self.rotation.tolist(),
            "translation": self.translation.tolist(),
            "quaternion": self.quaternion.tolist(),
            "confidence": self.confidence,
            "residual": self.residual,
            "singular_values": self.singular_values.tolist(),
            "seconds": self.seconds,
            "hypothesis": self.diagnostics.get("hypothesis"),
            "fit": self.diagnostics.get("fit"),
            "runner_up": self.diagnostics.get("runner_up"),
            "searched": self.diagnostics.get("searched"),
            "ambiguous": self.ambiguous,
        }


def _describe(cloud: CloudLike, default: str) -> str:
    return os.fspath(cloud) if isinstance(cloud, (str, os.PathLike)) else default


#: Largest cloud encoded whole (``points=None``): the encoder's edge features grow as N · k · H, and
#: 65,536 points of the ``tiny`` encoder peak at about 1.2 GB (measured: 8,192 points 0.49 GB,
#: 32,768 points 0.80 GB of resident memory). Larger clouds must be subsampled (``points``).
MAX_ENCODED_POINTS = 65_536

#: Largest coordinate magnitude accepted: squared distances of any cloud stay finite in float64.
MAX_COORDINATE = 1e100


def _array_of(cloud: CloudLike, name: str, seed: int) -> np.ndarray:
    """The raw ``[N, ...]`` float64 array behind any :data:`CloudLike`."""
    if isinstance(cloud, (str, os.PathLike)):
        return read_points(cloud, seed=seed)
    if isinstance(cloud, torch.Tensor):
        if cloud.is_complex():
            raise InputError(f"{name}: complex points are not coordinates")
        return cloud.detach().to("cpu", torch.float64).numpy()
    if type(cloud).__module__.startswith("open3d") and hasattr(cloud, "points"):
        return np.asarray(cloud.points, dtype=np.float64)
    arr = np.asarray(cloud) if isinstance(cloud, np.ndarray) else None
    if arr is not None and not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise InputError(f"{name}: an array of {arr.dtype} is not coordinates (need integers or floats)")
    try:
        return np.asarray(cloud, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: cannot use a {type(cloud).__name__} as a point cloud") from None


def as_points(cloud: CloudLike, name: str, *, min_points: int = 1, seed: int = 0) -> np.ndarray:
    """Validate and convert any :data:`CloudLike` to ``[N, 3]`` float64 (C-contiguous).

    Raises :class:`~equivreg.errors.InputError` naming ``name`` for a wrong shape, NaN/Inf, fewer than
    ``min_points`` points, coordinates beyond :data:`MAX_COORDINATE`, or collinear/coincident points.
    """
    pts = np.ascontiguousarray(_array_of(cloud, name, seed), dtype=np.float64)  # views with any strides
    if pts.ndim == 2 and pts.shape[0] == 3 and pts.shape[1] != 3:
        raise InputError(f"{name}: expected points as rows [N, 3], got {list(pts.shape)} (transposed? pass cloud.T)")
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{name}: expected points of shape [N, 3], got {list(pts.shape)}")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise InputError(f"{name}: {int(bad.sum())} of {len(pts)} points contain NaN or Inf")
    if len(pts) < min_points:
        raise InputError(f"{name}: {len(pts)} points; the encoder needs at least {min_points} (its neighbours k + 1)")
    if float(np.abs(pts).max()) > MAX_COORDINATE:
        raise InputError(f"{name}: coordinates up to {float(np.abs(pts).max()):.3g}: beyond {MAX_COORDINATE:g}, "
                         "where squared distances overflow; rescale the cloud")
    check_cloud_rank(torch.from_numpy(pts), name=name)
    return pts


def _check_options(pairs: object, points: int | None, batch_size: int, seed: int, votes: int, device: str | torch.device,
                   names: Sequence[tuple[str, str]] | None) -> torch.device:
    """Refuse misuse of :func:`register_many` with one clear :class:`InputError`; returns the device."""
    if isinstance(pairs, (str, os.PathLike, np.ndarray, torch.Tensor)) or not isinstance(pairs, Sequence):
        raise InputError(f"pairs must be a list of (source, target) tuples, got a {type(pairs).__name__}")
    for i, pair in enumerate(pairs):
        if isinstance(pair, (str, bytes)) or not isinstance(pair, Sequence) or len(pair) != 2:
            raise InputError(f"pairs[{i}] must be a (source, target) tuple, got {type(pair).__name__}")
    if names is not None and (len(names) != len(pairs) or any(len(n) != 2 for n in names)):
        raise InputError(f"names must hold one (source, target) label per pair: {len(pairs)} pairs, {len(names)} names")
    for label, value, low in (("points", points, 1), ("batch_size", batch_size, 1), ("seed", seed, 0), ("votes", votes, 1)):
        if value is None and label == "points":
            continue
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < low:
            raise InputError(f"{label} must be an integer >= {low}, got {value!r}")
    try:
        dev = torch.device(device)
    except (RuntimeError, TypeError):
        raise InputError(f"device {device!r} is not a torch device (e.g. 'cpu', 'cuda', 'cuda:1')") from None
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise InputError(f"device {device!r}: CUDA is not available on this machine (torch {torch.__version__}); use 'cpu'")
    return dev


def _subsample(points: np.ndarray, n: int | None, sampling: str, rng: np.random.Generator) -> np.ndarray:
    if n is None:
        return points
    if sampling == "fps":
        return farthest_point_sample(points, n)
    if sampling == "random":
        return random_sample(points, n, rng)
    raise InputError(f"sampling must be 'fps' or 'random', got {sampling!r}")


def register_many(
    pairs: Sequence[tuple[CloudLike, CloudLike]],
    *,
    model: EquivRegModel | str | os.PathLike[str] | None = None,
    points: int | None = 1024,
    sampling: Literal["fps", "random"] = "fps",
    precision: Literal["auto", "float32", "float64"] = "auto",
    batch_size: int = 8,
    seed: int = 0,
    device: str | torch.device = "cpu",
    names: Sequence[tuple[str, str]] | None = None,
    progress: bool = False,
    refine: Literal["fast", "icp", "none"] | None = "fast",
    votes: int = 1,
    match_points: bool = True,
    align: Literal["verify", "features", "axes", "search"] = "verify",
) -> list[RegistrationResult]:
    """Register many ``(source, target)`` pairs, encoding clouds in batches; results in input order.

    Args:
        pairs: ``(source, target)`` clouds (paths, arrays, tensors, Open3D clouds).
        model: an :class:`~equivreg.models.EquivRegModel`, a weights name or a checkpoint path
            (``None``: the default model).
        points: clouds with more points are subsampled to this many (``None``: use every point).
        match_points: subsample both clouds of a pair to the same count (the smaller cloud's, at most
            ``points``), so that the encoder sees one density on both sides: its kNN neighbourhoods,
            and so its features, change with density.
        sampling: ``"fps"`` (farthest-point; orientation-independent, so rotated copies stay exact) or
            ``"random"`` (seeded).
        precision: dtype of the encoder; ``"auto"``: float32 for trained models, float64 for untrained
            ones, whose only use is exact registration of rotated copies (their mean-pooled features
            cancel to ~1e-4 of the per-point values, so float32 would cost them ~1e-3°). The alignment
            always runs in float64. The model is moved to ``device`` and this dtype in place.
        batch_size: clouds per forward pass (on CPU larger batches bring no speed, only memory).
        seed: seeds random subsampling, mesh surface sampling and ball neighbourhoods.
        device: where the encoder runs.
        names: ``(source, target)`` labels for messages and results (default: the paths, or
            ``source``/``target``).
        progress: show progress bars on stderr (when it is a terminal).
        votes: encode clouds larger than ``points`` this many times — the ``sampling`` subset plus
            ``votes − 1`` random ones — and average their features: still equivariant, less sampling
            noise in ``Q`` (for trained models; rotated copies are exact only with ``votes=1``).
        align: which global hypotheses are formed (:mod:`equivreg.hypotheses`). ``"features"``: the
            paper's closed form, Kabsch on the encoder's features ``Q``. ``"axes"``: the clouds'
            principal axes, their signs chosen by ``Q`` (closed form; ``"features"`` where two
            variances of either cloud are within :data:`~equivreg.hypotheses.MIN_GAP`). ``"verify"``
            (default): the ``"features"`` rotation and the rotations between the principal frames
            (:func:`~equivreg.hypotheses.frame_rotations`: the four sign choices of the axes, or the
            frame spun about its third axis where two variances are close), the one that fits best
            (:func:`~equivreg.hypotheses.verify`) wins, and when even that fit is poor (more than
            :data:`~equivreg.hypotheses.SEARCH_FIT` point spacings, refined modes only) the
            ``"search"`` set is verified too — robust on shapes
            (where the axes are sharper than the features) and on partial scans (where the features
            are). ``"search"``: ``"verify"``'s hypotheses and 128 more spread over all rotations
            (:func:`~equivreg.hypotheses.search_rotations`), for partial scans of scenes where neither
            the features nor the principal axes come near the truth (the results page's 3DMatch
            pairs, against the frames and features alone: means 46–58° → 20–39°, median at 180°
            28° → 7.6°; 3–5× slower). All are equivariant and global: the error
            does not depend on the start.
        refine: ``"fast"`` (default): every hypothesis gets
            :data:`~equivreg.hypotheses.POLISH_STEPS` point-to-plane ICP steps on each cloud at up
            to ``points`` points (not cut to the pair's matched count) before they are compared
            (:func:`~equivreg.hypotheses.polish`), so a nearly right hypothesis is judged at its converged fit; ``"icp"``: then Open3D point-to-plane ICP
            on every point from every polished pose, and the polished and refined poses compared
            together (slower; on the results page better on noise, not on resampled shapes); ``"none"`` (or ``None``): the
            hypotheses as formed, compared by point distances with the centroids aligned (no
            iteration at all). Refined results keep the hypothesis before refinement as
            ``diagnostics["global_rotation"]`` / ``["global_translation"]``.

    Diagnostics: ``hypothesis`` (``"features"``, ``"axes"`` or ``"search"``: which was kept),
    ``searched`` (whether the ``"search"`` set was among the hypotheses), ``fit`` (its
    :func:`~equivreg.hypotheses.alignment_score` on the compared points, input units:
    point-to-plane when refined, point distances otherwise), ``runner_up`` (``{"fit_ratio",
    "angle_deg"}`` of the best pose at least :data:`~equivreg.hypotheses.DISTINCT_DEG` away, or
    ``None``: a ratio near 1 means another pose fits as well — a symmetric shape).
    """
    device = _check_options(pairs, points, batch_size, seed, votes, device, names)
    if not isinstance(model, EquivRegModel):
        model = load_model(model)
    if align not in ("verify", "features", "axes", "search"):
        raise InputError(f"align must be 'verify', 'features', 'axes' or 'search', got {align!r}")
    refine = "none" if refine is None else refine
    if refine not in ("fast", "icp", "none"):
        raise InputError(f"refine must be 'fast', 'icp' or 'none', got {refine!r}")
    if precision == "auto":
        precision = "float32" if model.trained else "float64"
    dtype = {"float32": torch.float32, "float64": torch.float64}.get(precision)
    if dtype is None:
        raise InputError(f"precision must be 'auto', 'float32' or 'float64', got {precision!r}")
    model = model.to(device=device, dtype=dtype).eval()
    min_points = model.encoder_config.k + 1
    if points is not None and points < min_points:
        raise InputError(f"points must be at least {min_points} for model {model.name!r} (its neighbours k + 1), got {points}")
    rng = np.random.default_rng(seed)
    start = time.perf_counter()

    # Each distinct input (same path or same object) is read and validated once.
    read: dict[object, int] = {}  # distinct input -> index in inputs
    inputs: list[np.ndarray] = []  # every point of each distinct input
    pair_inputs: list[tuple[int, int]] = []
    labels: list[tuple[str, str]] = []
    for i, (src, tgt) in enumerate(tqdm(pairs, desc="preparing", unit="pair", disable=None if progress else True)):
        ends, pair_labels = [], []
        for cloud, role in ((src, "source"), (tgt, "target")):
            default = f"{role} #{i}" if len(pairs) > 1 else role
            name = names[i][role == "target"] if names is not None else _describe(cloud, default)
            key = os.fspath(cloud) if isinstance(cloud, (str, os.PathLike)) else id(cloud)
            if key not in read:
                read[key] = len(inputs)
                inputs.append(as_points(cloud, name, min_points=min_points, seed=seed))
            ends.append(read[key])
            pair_labels.append(name)
        pair_inputs.append((ends[0], ends[1]))
        labels.append((pair_labels[0], pair_labels[1]))

    # Each (input, point count) is sampled and encoded once, so registering many scans against one
    # model cloud costs one encoding of it.
    clouds: list[list[np.ndarray]] = []  # per (input, count): its normalised subsamples (one per vote)
    samples: list[np.ndarray] = []  # per (input, count): the first subsample, unnormalised
    slot_input: list[int] = []  # the input each slot samples
    slots: dict[tuple[int, int | None], int] = {}
    pair_slots: list[tuple[int, int]] = []
    for a, b in pair_inputs:
        n = points
        if match_points and points is not None:  # both clouds at one density: the smaller count
            n = min(points, len(inputs[a]), len(inputs[b]))
        ends = []
        for inp in (a, b):
            count = n if n is not None and len(inputs[inp]) > n else None
            if count is None and len(inputs[inp]) > MAX_ENCODED_POINTS:
                raise InputError(f"{labels[len(pair_slots)][inp == b]}: {len(inputs[inp])} points to encode whole (points=None); "
                                 f"at most {MAX_ENCODED_POINTS} are (memory): subsample with points=N (CLI: --points N)")
            if (inp, count) not in slots:
                pts = inputs[inp]
                slots[(inp, count)] = len(clouds)
                slot_input.append(inp)
                subsets = [_subsample(pts, count, sampling, rng)]
                if count is not None:
                    subsets += [random_sample(pts, count, rng) for _ in range(votes - 1)]
                clouds.append([normalize_cloud(sub)[0] for sub in subsets])
                samples.append(subsets[0])
            ends.append(slots[(inp, count)])
        pair_slots.append((ends[0], ends[1]))
    if not clouds:
        return []
    # Hypotheses are verified on each cloud at up to `points` points, not at the pair's matched count:
    # the denser cloud keeps its resolution (ModelNet10 test shapes, 1024 vs 512 points, the 180° column of
    # `equivreg benchmark modelnet-density --dataset modelnet10 --limit 120`, 119 pairs: 15.7° mean when
    # verified on 512 vs 512, 12.7° so; both with hypotheses.frame_rotations).
    verified_on: dict[int, np.ndarray] = {}
    for inp in dict.fromkeys(slot_input):
        count = points if points is not None and len(inputs[inp]) > points else None
        known = slots.get((inp, count))
        verified_on[inp] = samples[known] if known is not None else _subsample(inputs[inp], count, sampling, rng)

    # Encode, one forward per group of equal point counts; a cloud's feature is its votes' mean.
    items = [(slot, sub) for slot, subs in enumerate(clouds) for sub in subs]
    sums: list[torch.Tensor | None] = [None] * len(clouds)
    by_size: dict[int, list[int]] = defaultdict(list)
    for idx, (_, sub) in enumerate(items):
        by_size[len(sub)].append(idx)
    bar = tqdm(total=len(items), desc="encoding", unit="cloud", disable=None if progress else True)
    with torch.no_grad(), torch.random.fork_rng(devices=[]), bar:
        torch.manual_seed(seed)
        for idxs in by_size.values():
            for j in range(0, len(idxs), batch_size):
                chunk = idxs[j : j + batch_size]
                batch = torch.from_numpy(np.stack([items[k][1] for k in chunk])).to(device=device, dtype=dtype)
                q = model.encode(batch).to("cpu", torch.float64)  # [b, C, 3]
                for k, qk in zip(chunk, q):
                    slot = items[k][0]
                    sums[slot] = qk if sums[slot] is None else sums[slot] + qk
                bar.update(len(chunk))
        features = [total / len(subs) for total, subs in zip(sums, clouds)]
        q_src = torch.stack([features[a] for a, _ in pair_slots])  # [P, C, 3]
        q_tgt = torch.stack([features[b] for _, b in pair_slots])
        alignment = model.align(q_src, q_tgt)
    frames = {inp: hypotheses.principal_frames(pts) for inp, pts in enumerate(inputs)} if align != "features" else {}

    steps = 0 if refine == "none" else hypotheses.POLISH_STEPS
    if refine == "icp":
        from .refine import refine_icp

    def choose(i: int) -> tuple[list[np.ndarray], list[str], hypotheses.Verified]:
        """Pair ``i``'s global hypotheses, their names and their verification."""
        a, b = pair_slots[i]
        cands, names = [alignment.rotation[i].numpy()], ["features"]
        if align != "features":
            (vals_s, axes_s), (vals_t, axes_t) = frames[slot_input[a]], frames[slot_input[b]]
            if align == "axes":
                if min(hypotheses.relative_gap(vals_s), hypotheses.relative_gap(vals_t)) >= hypotheses.MIN_GAP:
                    cands, names = [hypotheses.feature_signed_axes(q_src[i].numpy(), q_tgt[i].numpy(), axes_s, axes_t)], ["axes"]
            else:
                frame = list(hypotheses.frame_rotations(vals_s, axes_s, vals_t, axes_t))
                cands += frame
                names += ["axes"] * len(frame)
                if align == "search":
                    spread = list(hypotheses.search_rotations(axes_s, axes_t))
                    cands += spread
                    names += ["search"] * len(spread)

        def icp(poses: np.ndarray) -> np.ndarray:  # every polished pose, on every point (the clouds prepared once)
            return refine_icp(inputs[slot_input[a]], inputs[slot_input[b]], poses)

        # verify adds the search over all rotations only where the kept fit is poor (a partial scan?)
        spread = hypotheses.search_rotations(axes_s, axes_t) if align == "verify" and steps > 0 else None
        verified = hypotheses.verify(verified_on[slot_input[a]], verified_on[slot_input[b]], cands, steps=steps,
                                     refine=icp if refine == "icp" else None, widen=spread)
        if verified.widened:
            cands, names = cands + list(spread), names + ["search"] * len(spread)
        return cands, names, verified

    # The k-d tree queries release the GIL: pairs are verified on every core at once.
    with ThreadPoolExecutor(max_workers=max(1, min(torch.get_num_threads(), len(pair_slots)))) as pool:
        chosen = list(pool.map(choose, range(len(pair_slots))))
    results = []
    for i, (a, b) in enumerate(pair_slots):
        src_pts, tgt_pts = inputs[slot_input[a]], inputs[slot_input[b]]
        cands, names, verified = chosen[i]
        best = verified.hypothesis
        c_src, c_tgt = src_pts.mean(axis=0), tgt_pts.mean(axis=0)  # of every point: the translation's best estimate
        s = alignment.singular_values[i].numpy()
        confidence = float((s[1] + s[2]) / (2.0 * s[0])) if s[0] > 0 else 0.0
        diagnostics = {"model": model.name, "points": [len(clouds[a][0]), len(clouds[b][0])], "votes": [len(clouds[a]), len(clouds[b])],
                       "align": align, "refine": refine}
        if refine == "none":
            R = cands[best]
            t = c_tgt - R @ c_src
        else:  # the global estimate is the kept hypothesis before its refinement
            diagnostics |= {"global_rotation": cands[best].tolist(), "global_translation": (c_tgt - cands[best] @ c_src).tolist()}
            R, t = verified.rotations[verified.best].copy(), verified.translations[verified.best].copy()
        runner = verified.runner_up
        diagnostics |= {"hypothesis": names[best], "fit": verified.scores[verified.best], "searched": "search" in names,
                        "runner_up": None if runner is None else {"fit_ratio": runner[0], "angle_deg": runner[1]}}
        resid = float((q_tgt[i] - q_src[i] @ torch.from_numpy(R).T).norm() / q_tgt[i].norm().clamp_min(1e-300))
        results.append(
            RegistrationResult(
                rotation=R,
                translation=t,
                singular_values=s,
                confidence=confidence,
                residual=resid,
                seconds=0.0,
                source=labels[i][0],
                target=labels[i][1],
                diagnostics=diagnostics,
            )
        )
    seconds = (time.perf_counter() - start) / len(pairs)  # everything, refinement included
    return [dataclasses.replace(r, seconds=seconds) for r in results]


def register(source: CloudLike, target: CloudLike, **kwargs: Any) -> RegistrationResult:
    """Estimate the rotation (and translation) that aligns ``source`` onto ``target``.

    ``target ≈ source @ result.rotation.T + result.translation``. Keyword arguments are those of
    :func:`register_many`.

    >>> import numpy as np, warnings
    >>> from equivreg.geometry import random_rotation
    >>> P = np.random.default_rng(0).normal(size=(500, 3)) * [1.0, 0.6, 0.3]
    >>> R = random_rotation(1, 180.0, generator=torch.Generator().manual_seed(1))[0].numpy()
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     res = register(P, P @ R.T + [1.0, 2.0, 3.0], model="init:tiny")
    >>> bool(np.abs(res.rotation - R).max() < 1e-4), bool(np.allclose(res.translation, [1, 2, 3], atol=1e-4))
    (True, True)
    """
    return register_many([(source, target)], **kwargs)[0]
