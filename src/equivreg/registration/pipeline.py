"""``register`` / ``register_many``: the stages in order — inputs, encoding, hypotheses, verification, result."""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any, NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from ..cloud import normalize_cloud, principal_frames
from ..errors import InputError
from ..models import EquivRegModel, load_model
from . import defaults
from .correspondence import Describer, Proposal, descriptor_poses, descriptor_proposal
from .encode import PairFeatures, Sampled, described_on, encode_pairs, sample
from .evaluation import Evaluation, evaluate
from .hypotheses import Hypotheses, frames_spun, pair_hypotheses
from .inputs import Cloud, CloudLike, read_inputs
from .judge import shipped_judge
from .options import Align, Descriptors, Features, Judging, Precision, RegistrationOptions, Refine
from .refine import Refiner, icp_spacing, poses, refine_icp
from .result import Diagnostics, RegistrationResult, RunnerUp
from .scoring import Verified
from .verification import Proposer, verify

__all__ = ["register", "register_many", "prepared_model", "learned_describer"]


def register_many(pairs: Sequence[tuple[CloudLike, CloudLike]], *, model: EquivRegModel | str | os.PathLike[str] | None = None,
                  options: RegistrationOptions | None = None, names: Sequence[tuple[str, str]] | None = None,
                  progress: bool = False, **overrides: Any) -> list[RegistrationResult]:
    """Register many ``(source, target)`` pairs, encoding the clouds whose features are needed (``features``)
    in batches; results in input order.

    ``model``: an :class:`~equivreg.models.EquivRegModel`, a weights name or a checkpoint path
    (``None``: the default). ``options`` (:class:`RegistrationOptions`), or any of its fields as keyword
    arguments (``align="search"``, ``refine="icp"``, ``points=2048``...). ``names``: ``(source, target)``
    labels for messages and results (default: the paths, or ``source``/``target``). ``progress``:
    progress bars on stderr (when it is a terminal). The model is moved to the options' device and dtype.
    """
    options = (options or RegistrationOptions()).replace(**overrides) if overrides else (options or RegistrationOptions())
    model, dtype, describe = prepared_model(model, options)
    start = time.perf_counter()
    inputs, pair_inputs, labels = read_inputs(pairs, names, min_points=model.encoder_config.k + 1, seed=options.seed, progress=progress)
    if not pair_inputs:
        return []
    sampled = sample(inputs, pair_inputs, labels, options, np.random.default_rng(options.seed))
    frames = {} if options.align is Align.FEATURES else {i: principal_frames(c.points) for i, c in enumerate(inputs)}
    wanted = [i for i, (a, b) in enumerate(pair_inputs) if _needs_features(options, frames.get(a), frames.get(b))]
    batch = _Batch(options, inputs, sampled, frames, encode_pairs(model, sampled, wanted, options, dtype, progress=progress), describe)
    # Pairs are verified in threads: numpy's matmuls and loops release the GIL (small_gicp's queries hold it
    # but run on every core themselves). Verifying the pairs that need no features while the encoder runs
    # for the others was slower (1.2-1.4x the time on 2 cores: they contend for the GIL and the cores).
    bar = tqdm(total=len(pair_inputs), desc="verifying", unit="pair", disable=None if progress else True)
    with ThreadPoolExecutor(max_workers=max(1, min(torch.get_num_threads(), len(pair_inputs)))) as pool, bar:
        batch.fits[:] = pool.map(batch.fit_on, range(len(inputs)))  # once per input, before the pairs that share it
        chosen = [bar.update() or item for item in pool.map(batch.choose, range(len(pair_inputs)))]
    results = [_result(i, chosen[i], sampled, batch.features.get(i), labels, model.name, options) for i in range(len(pair_inputs))]
    seconds = (time.perf_counter() - start) / len(pair_inputs)  # everything, refinement included
    return [dataclasses.replace(r, seconds=seconds) for r in results]


def prepared_model(model: EquivRegModel | str | os.PathLike[str] | None, options: RegistrationOptions) -> tuple[EquivRegModel, torch.dtype, Describer | None]:
    """The model on the options' device in its dtype (``precision``), and its learned describer where
    ``descriptors`` takes it; an option the model cannot serve raises :class:`~equivreg.errors.InputError`."""
    model = model if isinstance(model, EquivRegModel) else load_model(model)
    trained = model.trained if options.precision is Precision.AUTO else options.precision is Precision.FLOAT32
    dtype = torch.float32 if trained else torch.float64
    model = model.to(device=options.device, dtype=dtype).eval()
    min_points = model.encoder_config.k + 1
    if options.descriptors is Descriptors.LEARNED and model.local is None:
        raise InputError(f"descriptors='learned': model {model.name!r} has no local descriptor network (use 'fpfh' or 'auto')")
    if options.points is not None and options.points < min_points:
        raise InputError(f"points must be at least {min_points} for model {model.name!r} (its neighbours k + 1), got {options.points}")
    # auto: a trained model's own descriptors; untrained ones match worse than FPFH (docs/training.md, recipe K)
    learned = options.descriptors is Descriptors.LEARNED or (options.descriptors is Descriptors.AUTO and model.local is not None and model.trained)
    return model, dtype, learned_describer(model, dtype) if learned else None


@dataclasses.dataclass
class _Batch:
    """A batch's inputs after sampling and encoding: what verifying each pair needs."""

    options: RegistrationOptions
    inputs: list[Cloud]
    sampled: Sampled
    frames: dict[int, tuple[np.ndarray, np.ndarray]]  # per input: its principal frame (none for align="features")
    features: dict[int, PairFeatures]  # per pair whose features were computed
    describe: Describer | None
    fits: list[Cloud] = dataclasses.field(default_factory=list)  # per input: the points its fit is measured on

    def fit_on(self, i: int) -> Cloud:
        """The denser of input ``i``'s scored sample and its descriptor sample (FPS: even spacing)."""
        scored = self.sampled.verified_on[i]
        if len(scored.points) >= min(len(self.inputs[i].points), defaults.DESCRIPTOR_POINTS):
            return scored
        known = self.sampled.described.get(i)
        return known if known is not None else described_on(self.inputs[i], self.options.sampling, self.options.seed)

    def choose(self, i: int) -> _Chosen:
        """Pair ``i``'s global hypotheses, their verification, the estimate and its fit."""
        options, inputs = self.options, self.inputs
        a, b = (self.sampled.slot_input[s] for s in self.sampled.pair_slots[i])
        f = self.features.get(i)
        found = pair_hypotheses(options.align, *((None,) * 3 if f is None else (f.rotation, f.source, f.target)),
                                self.frames.get(a), self.frames.get(b), polished=options.refine is not Refine.NONE)
        src, tgt, fit_a, fit_b = self.sampled.verified_on[a], self.sampled.verified_on[b], self.fits[a], self.fits[b]
        dense = options.refine is Refine.ICP or (options.refine is Refine.FAST and _finished(inputs[a], inputs[b]))
        icp, finish = _icp(inputs[a], inputs[b], fit_a, fit_b) if dense else (None, None)
        steps = 0 if options.refine is Refine.NONE else defaults.POLISH_STEPS
        propose = _proposer(fit_a, fit_b, options, self.describe) if found.descriptors else None
        refined = defaults.DENSE_ICP_POSES if _finished(inputs[a], inputs[b]) else defaults.ICP_POSES
        verified = verify(src.points, tgt.points, found.rotations, steps=steps, refine=icp if options.refine is Refine.ICP else None,
                          propose=propose, normals=(src.normals, tgt.normals), refined_poses=refined,
                          judge=shipped_judge() if options.judging is Judging.LEARNED else None)
        if options.refine is Refine.NONE:  # the hypothesis itself, centroids of every point aligned
            R = found.rotations[verified.hypothesis]
            t, global_pose = inputs[b].points.mean(axis=0) - R @ inputs[a].points.mean(axis=0), None
        else:  # the global estimate is the kept hypothesis before its refinement
            T = poses(verified.rotations[verified.best : verified.best + 1], verified.translations[verified.best : verified.best + 1])[0]
            if dense:  # refine="icp" refined it on the fit's samples already; the default's finish does so here
                T = finish(T if options.refine is Refine.ICP else icp(T[None])[0])
            global_pose = verified.start.copy()
            R, t = T[:3, :3].copy(), T[:3, 3].copy()
        fit = evaluate(fit_a.points, fit_b.points, poses(R[None], t[None])[0])
        return _Chosen(found, verified, R, t, global_pose, fit, (len(fit_a.points), len(fit_b.points)), dense)


def _needs_features(options: RegistrationOptions, frames_source: tuple[np.ndarray, np.ndarray] | None,
                    frames_target: tuple[np.ndarray, np.ndarray] | None) -> bool:
    """Whether a pair's learned features are computed (:class:`~equivreg.registration.Features`): always
    for the closed forms that are made of them, else where its principal frames are spun."""
    if options.features is Features.ALWAYS or options.align in (Align.FEATURES, Align.AXES):
        return True
    return frames_spun(frames_source[0], frames_target[0])


def _finished(source: Cloud, target: Cloud) -> bool:
    """Whether the default (``refine="fast"``) finishes the kept pose by ICP on every point: where both
    inputs have more than ``FINISH_POINTS`` (the polish saw a sample of them; docs/tuning.md)."""
    return min(len(source.points), len(target.points)) > defaults.FINISH_POINTS


def _icp(source: Cloud, target: Cloud, coarse_source: Cloud, coarse_target: Cloud) -> tuple[Refiner, Callable[[np.ndarray], np.ndarray]]:
    """``refine="icp"`` coarse to fine: verification's best poses refined on the ``coarse_`` samples (the
    dense ones the fit is measured on), then the kept pose ``[4, 4]`` on every point (where the samples are not
    all of them), both within ``ICP_THRESHOLD`` spacings of every target point: at the sparser samples'
    own spacing the poses slid (3DMatch whole fragments, docs/tuning.md)."""
    near = defaults.ICP_THRESHOLD * icp_spacing(target.points)
    whole = len(coarse_source.points) == len(source.points) and len(coarse_target.points) == len(target.points)

    def finish(T: np.ndarray) -> np.ndarray:
        return T if whole else refine_icp(source.points, target.points, T, threshold=near)

    return (lambda T: refine_icp(coarse_source.points, coarse_target.points, T, threshold=near)), finish


def learned_describer(model: EquivRegModel, dtype: torch.dtype) -> Describer:
    """``model.describe`` of two clouds, each centred on its centroid and both scaled by one length (the
    target's RMS radius to 0.5, as the encoder's inputs): the descriptors see offsets only, at one scale."""
    device = next(model.parameters()).device

    def describe(source: np.ndarray, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        normalised, _, scale = normalize_cloud(target)
        with torch.no_grad():
            return tuple(model.describe(torch.from_numpy(c).to(device, dtype)[None])[0].to("cpu", torch.float64).numpy()
                         for c in ((source - source.mean(axis=0)) / scale, normalised))

    return describe


def _proposer(dense_source: Cloud, dense_target: Cloud, options: RegistrationOptions, describe: Describer | None) -> Proposer:
    """Descriptor poses of a pair. Learned (``describe``): on the scored clouds, at the density they were
    trained at. FPFH: on the scored clouds, or where the ``dense_`` samples (the ones the fit
    is measured on) have more points, on those (FPFH of 1024 points of a room describes metre-wide
    patches) — and only then with their matches' support, which at the scored density chose worse
    than the fit alone (``SUPPORT_TIE`` in docs/tuning.md)."""
    def propose(src: np.ndarray, tgt: np.ndarray, normals: tuple[np.ndarray, np.ndarray]) -> Proposal:
        if describe is not None:
            return Proposal(descriptor_poses(src, tgt, describe=describe, seed=options.seed))
        if len(dense_source.points) <= len(src) and len(dense_target.points) <= len(tgt):
            return Proposal(descriptor_poses(src, tgt, normals=normals, seed=options.seed))
        return descriptor_proposal(dense_source.points, dense_target.points, normals=(dense_source.normals, dense_target.normals),
                                   seed=options.seed)

    return propose


class _Chosen(NamedTuple):
    """What verification chose for a pair: the estimate ``target ≈ R·source + t``, the global pose it
    was refined from (``None`` unrefined) and its :func:`~equivreg.registration.evaluate` fit."""

    found: Hypotheses
    verified: Verified
    R: np.ndarray
    t: np.ndarray
    global_pose: np.ndarray | None
    fit: Evaluation
    fit_points: tuple[int, int]  # points of each cloud the fit was measured on
    icp_on_every_point: bool  # whether ICP refined the kept pose on every point (up to ICP_POINTS)


def _result(i: int, chosen: _Chosen, sampled: Sampled, features: PairFeatures | None, labels: list[tuple[str, str]],
            model_name: str, options: RegistrationOptions) -> RegistrationResult:
    """Pair ``i``'s :class:`RegistrationResult` from its verification (and its features, where computed)."""
    slot_a, slot_b = sampled.pair_slots[i]
    found, verified, R, t, fit = chosen.found, chosen.verified, chosen.R, chosen.t, chosen.fit
    names = found.names + ["descriptors"] * verified.proposed
    runner = verified.runner_up
    before = (None, None) if chosen.global_pose is None else (chosen.global_pose[:3, :3], chosen.global_pose[:3, 3])
    diagnostics = Diagnostics(model=model_name, points=(len(sampled.clouds[slot_a][0]), len(sampled.clouds[slot_b][0])),
                              votes=(len(sampled.clouds[slot_a]), len(sampled.clouds[slot_b])), align=options.align,
                              refine=options.refine, hypothesis=names[verified.hypothesis], fit=verified.scores[verified.best],
                              searched=verified.widened or options.align is Align.SEARCH, runner_up=None if runner is None else RunnerUp(*runner),
                              global_rotation=before[0], global_translation=before[1], fit_points=chosen.fit_points,
                              icp_on_every_point=chosen.icp_on_every_point, encoded=features is not None,
                              judged=verified.judged)
    s = resid = conditioning = None
    if features is not None:
        s, q_src, q_tgt = features.singular_values, features.source, features.target
        resid = float(np.linalg.norm(q_tgt - q_src @ R.T) / max(np.linalg.norm(q_tgt), 1e-300))
        conditioning = float((s[1] + s[2]) / (2.0 * s[0])) if s[0] > 0 else 0.0
    return RegistrationResult(rotation=R, translation=t, fitness=fit.fitness, inlier_rmse=fit.inlier_rmse,
                              inlier_threshold=fit.threshold, singular_values=s, feature_conditioning=conditioning,
                              residual=resid, seconds=0.0, diagnostics=diagnostics, source=labels[i][0], target=labels[i][1])


def register(source: CloudLike, target: CloudLike, **kwargs: Any) -> RegistrationResult:
    """Estimate the rotation (and translation) that aligns ``source`` onto ``target``.

    ``target ≈ source @ result.rotation.T + result.translation``. Keyword arguments are those of
    :func:`register_many` (``model``, ``options`` or any option by name).

    >>> import numpy as np, warnings
    >>> from equivreg.geometry import random_rotation
    >>> P = np.random.default_rng(0).normal(size=(500, 3)) * [1.0, 0.6, 0.3]
    >>> R = random_rotation(1, 180.0, generator=torch.Generator().manual_seed(1))[0].numpy()
    >>> with warnings.catch_warnings():
    ...     warnings.simplefilter("ignore")
    ...     res = register(P, P @ R.T + [1.0, 2.0, 3.0], model="init:tiny")
    >>> bool(np.abs(res.rotation - R).max() < 1e-4), bool(np.allclose(res.translation, [1, 2, 3], atol=1e-4)), res.fitness == 1.0
    (True, True, True)
    """
    return register_many([(source, target)], **kwargs)[0]
