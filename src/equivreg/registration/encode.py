"""The encoding stage: each distinct (input, point count) sampled and encoded once, in batches.

Registering many scans against one model cloud costs one encoding of it. A cloud's feature is the
mean of its votes' features (the ``sampling`` subset plus ``votes − 1`` random ones). An input of
more than ``DESCRIPTOR_POINTS`` is farthest-point sampled once: its scored sample is the first points
of its descriptor sample (farthest-point sampling is greedy, so a prefix of it is a sample itself).
"""

from __future__ import annotations

import warnings
from collections import defaultdict
from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
import torch
from tqdm import tqdm

from ..cloud import farthest_point_indices, normalize_cloud, random_indices
from ..errors import InputError
from ..models import EquivRegModel
from . import defaults
from .inputs import Cloud
from .options import RegistrationOptions, Sampling

__all__ = ["Sampled", "sample", "encode", "described_on", "PairFeatures", "encode_pairs"]


@dataclass(frozen=True)
class Sampled:
    """The encoder's inputs of a batch of pairs, and the clouds verification sees."""

    clouds: list[list[np.ndarray]]  # per slot (input, count): its normalised subsamples, one per vote
    slot_input: list[int]  # the input each slot samples
    pair_slots: list[tuple[int, int]]  # per pair: its source and target slot
    #: per input: the points verification scores it on (up to ``points``, not cut to the pair's count),
    #: with their normals where the input had them
    verified_on: dict[int, Cloud]
    #: per input whose scored sample was cut from its descriptor sample (:func:`described_on`): that sample
    described: dict[int, Cloud]


def _sample(cloud: Cloud, n: int | None, sampling: Sampling, rng: np.random.Generator, pool_size: int | None = None) -> Cloud:
    """``n`` points of ``cloud`` (with their normals) by ``sampling``; all of them for ``None``; FPS picks
    from about ``pool_size`` of them (default ``FPS_POOL``)."""
    if n is None:
        return cloud
    if sampling is Sampling.FPS:  # from every ⌊N / pool_size⌋-th point (at least n of them): FPS costs N · n
        pool = np.arange(0, len(cloud.points), max(1, len(cloud.points) // max(pool_size or defaults.FPS_POOL, n)))
        idx = pool[farthest_point_indices(cloud.points[pool], n)]
    else:
        idx = random_indices(len(cloud.points), n, rng)
    return Cloud(cloud.points[idx], None if cloud.normals is None else cloud.normals[idx])


def described_on(cloud: Cloud, sampling: Sampling, seed: int) -> Cloud:
    """The points of an input that descriptor poses are matched on: up to ``DESCRIPTOR_POINTS`` of it
    (all of a smaller cloud), denser than the scored sample where the input has more points."""
    count = defaults.DESCRIPTOR_POINTS if len(cloud.points) > defaults.DESCRIPTOR_POINTS else None
    return _sample(cloud, count, sampling, np.random.default_rng(seed), defaults.DESCRIPTOR_POOL)


def sample(inputs: list[Cloud], pair_inputs: list[tuple[int, int]], labels: list[tuple[str, str]],
           options: RegistrationOptions, rng: np.random.Generator) -> Sampled:
    """Subsample every input of every pair (``match_points``: both clouds of a pair to one count)."""
    points = options.points
    described: dict[int, Cloud] = {}

    def first_sample(inp: int, count: int | None) -> Cloud:
        """The ``sampling`` subset of ``count`` points of input ``inp``: by FPS of a dense input, the first
        ``count`` of its descriptor sample (the same points where both pick from every point: up to
        twice ``DESCRIPTOR_POOL``)."""
        cloud = inputs[inp]
        if count is None or options.sampling is not Sampling.FPS or not count <= defaults.DESCRIPTOR_POINTS < len(cloud.points):
            return _sample(cloud, count, options.sampling, rng)
        if inp not in described:
            described[inp] = described_on(cloud, options.sampling, options.seed)
        dense = described[inp]
        return Cloud(dense.points[:count], None if dense.normals is None else dense.normals[:count])

    clouds: list[list[np.ndarray]] = []
    firsts: list[Cloud] = []  # per slot: the first subsample, unnormalised
    slot_input: list[int] = []
    slots: dict[tuple[int, int | None], int] = {}
    pair_slots: list[tuple[int, int]] = []
    for i, (a, b) in enumerate(pair_inputs):
        n = points
        if options.match_points and points is not None:  # both clouds at one density: the smaller count
            n = min(points, len(inputs[a].points), len(inputs[b].points))
        ends = []
        for inp in (a, b):
            size = len(inputs[inp].points)
            count = n if n is not None and size > n else None
            if count is None and size > defaults.MAX_ENCODED_POINTS:
                raise InputError(f"{labels[i][inp == b]}: {size} points to encode whole (points=None); at most "
                                 f"{defaults.MAX_ENCODED_POINTS} are (memory): subsample with points=N (CLI: --points N)")
            if (inp, count) not in slots:
                slots[(inp, count)] = len(clouds)
                slot_input.append(inp)
                first = first_sample(inp, count)
                subsets = [first.points]
                if count is not None:
                    subsets += [inputs[inp].points[random_indices(size, count, rng)] for _ in range(options.votes - 1)]
                clouds.append([normalize_cloud(sub)[0] for sub in subsets])
                firsts.append(first)
            ends.append(slots[(inp, count)])
        pair_slots.append((ends[0], ends[1]))
    verified_on: dict[int, Cloud] = {}
    for inp in dict.fromkeys(slot_input):
        size = len(inputs[inp].points)
        count = points if points is not None and size > points else None
        known = slots.get((inp, count))
        verified_on[inp] = firsts[known] if known is not None else first_sample(inp, count)
    return Sampled(clouds, slot_input, pair_slots, verified_on, described)


def encode(model: EquivRegModel, clouds: list[list[np.ndarray]], options: RegistrationOptions, dtype: torch.dtype,
           *, progress: bool = False) -> list[torch.Tensor]:
    """Each slot's feature ``[C, 3]`` (float64): one forward per group of equal point counts, in
    batches of ``batch_size``; a slot's feature is the mean of its votes'."""
    items = [(slot, sub) for slot, subs in enumerate(clouds) for sub in subs]
    sums: list[torch.Tensor | None] = [None] * len(clouds)
    by_size: dict[int, list[int]] = defaultdict(list)
    for idx, (_, sub) in enumerate(items):
        by_size[len(sub)].append(idx)
    forward = compiled(model) if options.compile else model.encode
    bar = tqdm(total=len(items), desc="encoding", unit="cloud", disable=None if progress else True)
    with torch.no_grad(), torch.random.fork_rng(devices=[]), bar:
        torch.manual_seed(options.seed)
        for idxs in by_size.values():
            for j in range(0, len(idxs), options.batch_size):
                chunk = idxs[j : j + options.batch_size]
                batch = torch.from_numpy(np.stack([items[k][1] for k in chunk])).to(device=options.device, dtype=dtype)
                q = forward(batch).to("cpu", torch.float64)  # [b, C, 3]
                for k, qk in zip(chunk, q):
                    slot = items[k][0]
                    sums[slot] = qk if sums[slot] is None else sums[slot] + qk
                bar.update(len(chunk))
    return [total / len(subs) for total, subs in zip(sums, clouds)]


class PairFeatures(NamedTuple):
    """A pair's learned features and the paper's closed form on them (float64 numpy)."""

    source: np.ndarray  # [C, 3]
    target: np.ndarray  # [C, 3]
    rotation: np.ndarray  # [3, 3] Kabsch of the features: target ≈ source @ rotation.T
    singular_values: np.ndarray  # [3] of their cross-covariance, descending


def encode_pairs(model: EquivRegModel, sampled: Sampled, pairs: list[int], options: RegistrationOptions, dtype: torch.dtype,
                 *, progress: bool = False) -> dict[int, PairFeatures]:
    """The features of the ``pairs`` (indices into ``sampled.pair_slots``): each of their slots
    encoded once (:func:`encode`), each pair's rotation by the model's alignment."""
    slots = sorted({s for i in pairs for s in sampled.pair_slots[i]})
    if not slots:
        return {}
    q = dict(zip(slots, encode(model, [sampled.clouds[s] for s in slots], options, dtype, progress=progress)))
    q_src = torch.stack([q[sampled.pair_slots[i][0]] for i in pairs])  # [P, C, 3]
    q_tgt = torch.stack([q[sampled.pair_slots[i][1]] for i in pairs])
    with torch.no_grad():
        alignment = model.align(q_src, q_tgt)
    return {i: PairFeatures(q_src[k].numpy(), q_tgt[k].numpy(), alignment.rotation[k].numpy(), alignment.singular_values[k].numpy())
            for k, i in enumerate(pairs)}


_COMPILED: list[Callable[[EquivRegModel, torch.Tensor], torch.Tensor]] = []  # EquivRegModel.encode, compiled once


def compiled(model: EquivRegModel) -> Callable[[torch.Tensor], torch.Tensor]:
    """``model.encode`` through ``torch.compile`` (one compiled function for every model; each new
    batch shape or dtype compiles again). Where inductor cannot compile (no C++ compiler, an
    unsupported build or device) but the plain encoder runs, a warning and the plain encoder from
    then on; an error of the plain encoder itself is raised as it is."""

    def forward(batch: torch.Tensor) -> torch.Tensor:
        try:
            if not _COMPILED:
                # fallback_random: torch.rand (ball neighbourhoods) draws as without compile
                _COMPILED.append(torch.compile(EquivRegModel.encode, options={"fallback_random": True}))
            return _COMPILED[0](model, batch)
        except Exception as err:  # the compilers' errors vary by torch version and platform
            failure = getattr(err, "inner_exception", None) or err
        q = model.encode(batch)  # raises if the input itself is at fault
        _COMPILED[:] = [EquivRegModel.encode]  # compiling failed: not tried again in this process
        text = str(failure).strip().splitlines()
        warnings.warn(f"compile=True: torch.compile failed ({type(failure).__name__}: {text[0] if text else ''}); "
                      "encoding without it", RuntimeWarning, stacklevel=2)
        return q

    return forward
