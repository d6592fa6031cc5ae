"""``register`` / ``register_many``: the stages in order — inputs, encoding, hypotheses, verification, result."""

from __future__ import annotations

import dataclasses
import os
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import numpy as np
import torch
from tqdm import tqdm

from ..cloud import principal_frames
from ..errors import InputError
from ..models import EquivRegModel, load_model
from . import defaults
from .correspondence import Proposal, descriptor_poses, descriptor_proposal
from .encode import Sampled, described_on, encode, sample
from .evaluation import evaluate
from .hypotheses import Hypotheses, pair_hypotheses
from .inputs import Cloud, CloudLike, read_inputs
from .options import Align, Precision, RegistrationOptions, Refine
from .refine import poses, refine_icp
from .result import Diagnostics, RegistrationResult, RunnerUp
from .scoring import Verified
from .verification import Proposer, verify

__all__ = ["register", "register_many"]


def register_many(pairs: Sequence[tuple[CloudLike, CloudLike]], *, model: EquivRegModel | str | os.PathLike[str] | None = None,
                  options: RegistrationOptions | None = None, names: Sequence[tuple[str, str]] | None = None,
                  progress: bool = False, **overrides: Any) -> list[RegistrationResult]:
    """Register many ``(source, target)`` pairs, encoding clouds in batches; results in input order.

    ``model``: an :class:`~equivreg.models.EquivRegModel`, a weights name or a checkpoint path
    (``None``: the default). ``options`` (:class:`RegistrationOptions`), or any of its fields as keyword
    arguments (``align="search"``, ``refine="icp"``, ``points=2048``...). ``names``: ``(source, target)``
    labels for messages and results (default: the paths, or ``source``/``target``). ``progress``:
    progress bars on stderr (when it is a terminal). The model is moved to the options' device and dtype.
    """
    options = (options or RegistrationOptions()).replace(**overrides) if overrides else (options or RegistrationOptions())
    model = model if isinstance(model, EquivRegModel) else load_model(model)
    trained = model.trained if options.precision is Precision.AUTO else options.precision is Precision.FLOAT32
    dtype = torch.float32 if trained else torch.float64
    model = model.to(device=options.device, dtype=dtype).eval()
    min_points = model.encoder_config.k + 1
    if options.points is not None and options.points < min_points:
        raise InputError(f"points must be at least {min_points} for model {model.name!r} (its neighbours k + 1), got {options.points}")
    start = time.perf_counter()
    inputs, pair_inputs, labels = read_inputs(pairs, names, min_points=min_points, seed=options.seed, progress=progress)
    if not pair_inputs:
        return []
    sampled = sample(inputs, pair_inputs, labels, options, np.random.default_rng(options.seed))
    features = encode(model, sampled.clouds, options, dtype, progress=progress)
    q_src = torch.stack([features[a] for a, _ in sampled.pair_slots])  # [P, C, 3]
    q_tgt = torch.stack([features[b] for _, b in sampled.pair_slots])
    with torch.no_grad():
        alignment = model.align(q_src, q_tgt)
    frames = {} if options.align is Align.FEATURES else {i: principal_frames(c.points) for i, c in enumerate(inputs)}

    def choose(i: int) -> tuple[Hypotheses, Verified]:
        """Pair ``i``'s global hypotheses and their verification."""
        a, b = (sampled.slot_input[s] for s in sampled.pair_slots[i])
        found = pair_hypotheses(options.align, alignment.rotation[i].numpy(), q_src[i].numpy(), q_tgt[i].numpy(),
                           frames.get(a), frames.get(b), polished=options.refine is not Refine.NONE)
        src, tgt = sampled.verified_on[a], sampled.verified_on[b]
        icp = (lambda poses: refine_icp(inputs[a].points, inputs[b].points, poses)) if options.refine is Refine.ICP else None
        steps = 0 if options.refine is Refine.NONE else defaults.POLISH_STEPS
        propose = _proposer(inputs[a], inputs[b], options) if found.descriptors else None
        verified = verify(src.points, tgt.points, found.rotations, steps=steps, refine=icp, propose=propose,
                          normals=(src.normals, tgt.normals))
        return found, verified

    # The k-d tree queries release the GIL: pairs are verified on every core at once.
    bar = tqdm(total=len(pair_inputs), desc="verifying", unit="pair", disable=None if progress else True)
    with ThreadPoolExecutor(max_workers=max(1, min(torch.get_num_threads(), len(pair_inputs)))) as pool, bar:
        chosen = [bar.update() or item for item in pool.map(choose, range(len(pair_inputs)))]
    results = [_result(i, *chosen[i], sampled, inputs, alignment, q_src, q_tgt, labels, model.name, options)
               for i in range(len(pair_inputs))]
    seconds = (time.perf_counter() - start) / len(pair_inputs)  # everything, refinement included
    return [dataclasses.replace(r, seconds=seconds) for r in results]


def _proposer(source: Cloud, target: Cloud, options: RegistrationOptions) -> Proposer:
    """Descriptor poses of a pair: on the scored clouds, or where an input has more points, on denser
    samples of both (:func:`~equivreg.registration.encode.described_on`: FPFH of 1024 points of a room
    describes metre-wide patches) — and only then with their matches' support, which at the scored
    density chose worse than the fit alone (``SUPPORT_TIE`` in docs/tuning.md)."""
    def propose(src: np.ndarray, tgt: np.ndarray, normals: tuple[np.ndarray, np.ndarray]) -> Proposal:
        if len(source.points) <= len(src) and len(target.points) <= len(tgt):
            return Proposal(descriptor_poses(src, tgt, normals=normals, seed=options.seed))
        dense = [described_on(c, options.sampling, options.seed) for c in (source, target)]
        return descriptor_proposal(dense[0].points, dense[1].points, normals=(dense[0].normals, dense[1].normals), seed=options.seed)

    return propose


def _result(i: int, found: Hypotheses, verified: Verified, sampled: Sampled, inputs, alignment, q_src: torch.Tensor,  # noqa: ANN001
            q_tgt: torch.Tensor, labels: list[tuple[str, str]], model_name: str, options: RegistrationOptions) -> RegistrationResult:
    """Pair ``i``'s :class:`RegistrationResult` from its verification."""
    slot_a, slot_b = sampled.pair_slots[i]
    a, b = sampled.slot_input[slot_a], sampled.slot_input[slot_b]
    names = found.names + ["descriptors"] * verified.proposed
    if options.refine is Refine.NONE:  # the hypothesis itself, centroids of every point aligned
        kept = found.rotations[verified.hypothesis]
        R, t, before = kept, inputs[b].points.mean(axis=0) - kept @ inputs[a].points.mean(axis=0), (None, None)
    else:  # the global estimate is the kept hypothesis before its refinement
        R, t = verified.rotations[verified.best].copy(), verified.translations[verified.best].copy()
        before = (verified.start[:3, :3].copy(), verified.start[:3, 3].copy())
    runner = verified.runner_up
    diagnostics = Diagnostics(model=model_name, points=(len(sampled.clouds[slot_a][0]), len(sampled.clouds[slot_b][0])),
                              votes=(len(sampled.clouds[slot_a]), len(sampled.clouds[slot_b])), align=options.align,
                              refine=options.refine, hypothesis=names[verified.hypothesis], fit=verified.scores[verified.best],
                              searched=verified.widened or options.align is Align.SEARCH, runner_up=None if runner is None else RunnerUp(*runner),
                              global_rotation=before[0], global_translation=before[1])
    fit = evaluate(sampled.verified_on[a].points, sampled.verified_on[b].points, poses(R[None], t[None])[0])
    s = alignment.singular_values[i].numpy()
    resid = float((q_tgt[i] - q_src[i] @ torch.from_numpy(R).T).norm() / q_tgt[i].norm().clamp_min(1e-300))
    return RegistrationResult(rotation=R, translation=t, fitness=fit.fitness, inlier_rmse=fit.inlier_rmse,
                              inlier_threshold=fit.threshold, singular_values=s,
                              feature_conditioning=float((s[1] + s[2]) / (2.0 * s[0])) if s[0] > 0 else 0.0,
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
