"""Training samples: stage 1 (one cloud + labelled queries) and stage 2 (pairs of one shape).

``fps=True`` draws the points as inference does (farthest-point sampling, here of a random pool of
twice the count), so that the encoder sees the same point density in training and at inference.
Every sample is a pure function of ``(seed, epoch, index)``, so runs are reproducible whatever the
number of worker processes. Clouds are normalised exactly as at inference
(:func:`~equivreg.cloud.normalize_cloud`: centroid at 0, RMS radius 0.5) and the queries
follow the same transform, so occupancy labels stay valid. Batches draw their point counts at random
(:class:`RandomCounts`), since a batch needs one count per tensor.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

from ..errors import InputError
from .datasets import ShapeDataset
from .perturb import rotation_by_protocol
from ..cloud import CANONICAL_RMS_RADIUS, farthest_point_sample, normalize_cloud

__all__ = ["OccupancySamples", "PairSamples", "ScanPairSamples", "EpochBatches", "RandomCounts", "make_loader"]


def _frame(points: np.ndarray, queries: np.ndarray, R: np.ndarray) -> dict[str, torch.Tensor]:
    """Rotate a cloud and its queries by ``R`` and normalise both with the cloud's transform:
    ``shape frame x = (normalised · scale + centroid) @ R``."""
    cloud, centroid, scale = normalize_cloud(points @ R.T)
    return {
        "points": torch.from_numpy(cloud).float(),
        "queries": torch.from_numpy((queries @ R.T - centroid) / scale).float(),
        "centroid": torch.from_numpy(centroid).float(),
        "scale": torch.tensor(scale, dtype=torch.float32),
    }


class _Samples(Dataset):
    def __init__(self, shapes: ShapeDataset, *, n_queries: int, noise: float, seed: int, fps: bool = False) -> None:
        if len(shapes) == 0:
            raise InputError("no shapes to sample from")
        self.shapes, self.n_queries, self.noise, self.seed, self.epoch = shapes, n_queries, noise, seed, 0
        self.fps = fps

    def set_epoch(self, epoch: int) -> None:
        """Draw other points, queries and poses from the same shapes."""
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.shapes)

    def _key(self, key: int | tuple[int, int]) -> tuple[int, int]:
        """``index`` or ``(epoch, index)``: a sampler may name the epoch with each index, so that
        epochs advance inside one long-lived loader."""
        return (int(key[0]), int(key[1])) if isinstance(key, tuple) else (self.epoch, int(key))

    def _rng(self, epoch: int, index: int) -> np.random.Generator:
        return np.random.default_rng([self.seed, epoch, index])

    def _draw(self, record, n: int, rng: np.random.Generator, crop: float = 1.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if record.queries is None:
            raise InputError(f"{record.name}: no occupancy labels (prepare the source first)")
        m = n if crop >= 1.0 else int(np.ceil(n / crop))  # a crop keeps n of m points: one count per batch
        if self.fps:  # inference's sampling: FPS of a random 2m; any prefix is again an FPS sample
            pool = record.surface[rng.choice(len(record.surface), size=min(2 * m, len(record.surface)), replace=False)]
            pts = farthest_point_sample(pool, m)
        else:
            pts = record.surface[rng.choice(len(record.surface), size=m, replace=m > len(record.surface))]
        if crop < 1.0:  # the n points on one side of a random plane (a partial view)
            d = rng.normal(size=3)
            pts = pts[np.argsort(pts @ d)[:n]]
        pts = pts + self.noise * rng.normal(size=pts.shape)
        qi = rng.choice(len(record.queries), size=self.n_queries, replace=self.n_queries > len(record.queries))
        return pts, record.queries[qi], record.occupancy[qi]


class OccupancySamples(_Samples):
    """Stage 1: ``points [n, 3]`` of a randomly rotated shape with noise σ, ``queries [Q, 3]`` and
    ``occupancy [Q]`` in the same (normalised) frame, the ``rotation`` applied, and the
    normalisation's ``centroid`` and ``scale``."""

    def __init__(self, shapes: ShapeDataset, *, n_points: int = 1024, n_queries: int = 2048, noise: float = 0.01,
                 max_angle_deg: float = 180.0, seed: int = 0, fps: bool = False) -> None:
        super().__init__(shapes, n_queries=n_queries, noise=noise, seed=seed, fps=fps)
        self.n_points, self.max_angle = n_points, max_angle_deg

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, index = self._key(key)
        rng = self._rng(epoch, index)
        pts, queries, occ = self._draw(self.shapes[index], self.n_points, rng)
        R = rotation_by_protocol(self.max_angle, rng)
        return {
            "index": torch.tensor(index),
            "epoch": torch.tensor(epoch),
            **_frame(pts, queries, R),
            "occupancy": torch.from_numpy(occ).float(),
            "rotation": torch.from_numpy(R).float(),
        }


class PairSamples(_Samples):
    """Stage 2: two clouds of one shape in different random poses, each with its own points, noise
    and queries; ``rotation`` maps source to target: in the shape's frame,
    ``target·scale_t + centroid_t ≈ (source·scale_s + centroid_s) @ rotation.T`` (the normalisation
    itself has no rotation)."""

    def __init__(self, shapes: ShapeDataset, *, n_points: int = 1200, n_queries: int = 2048, noise: float = 0.01,
                 seed: int = 0, fps: bool = False, crop: float = 1.0) -> None:
        super().__init__(shapes, n_queries=n_queries, noise=noise, seed=seed, fps=fps)
        self.n_points, self.crop = n_points, crop

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, index = self._key(key)
        rng = self._rng(epoch, index)
        record = self.shapes[index]
        out: dict[str, torch.Tensor] = {"index": torch.tensor(index), "epoch": torch.tensor(epoch)}
        poses = []
        for side in ("source", "target"):
            pts, queries, occ = self._draw(record, self.n_points, rng, self.crop)
            R = rotation_by_protocol(180.0, rng)
            poses.append(R)
            out.update({f"{side}_{k}": v for k, v in _frame(pts, queries, R).items()})
            out[f"{side}_occupancy"] = torch.from_numpy(occ).float()
        out["rotation"] = torch.from_numpy(poses[1] @ poses[0].T).float()
        return out


class ScanPairSamples(Dataset):
    """Stage 3 (real scans): one 7-Scenes frame sampled twice — two disjoint random subsets of its
    points, with noise σ, each in a random pose (the paper's ``7scenes-resample``); no occupancy.
    ``frames`` picks the frames of a :class:`~equivreg.data.scans.SevenScenesSequence`."""

    def __init__(self, sequence, frames: Sequence[int] | None = None, *, n_points: int = 1024, noise: float = 0.0,
                 stride: int = 2, seed: int = 0) -> None:
        self.sequence, self.frames = sequence, list(sequence.frames if frames is None else frames)
        if not self.frames:
            raise InputError("no frames to sample from")
        self.n_points, self.noise, self.stride, self.seed, self.epoch = n_points, noise, stride, seed, 0
        self._cache: dict[int, np.ndarray] = {}

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, key: int | tuple[int, int]) -> dict[str, torch.Tensor]:
        epoch, index = (int(key[0]), int(key[1])) if isinstance(key, tuple) else (self.epoch, int(key))
        rng = np.random.default_rng([self.seed, epoch, index])
        frame = self.frames[index]
        if frame not in self._cache:
            self._cache[frame] = self.sequence.points(frame, stride=self.stride)
        pts = self._cache[frame]
        if len(pts) < 2 * self.n_points:
            raise InputError(f"frame {frame}: {len(pts)} points, need {2 * self.n_points} for two disjoint samples")
        perm = rng.permutation(len(pts))
        out: dict[str, torch.Tensor] = {"index": torch.tensor(index), "epoch": torch.tensor(epoch)}
        poses = []
        for side, idx in (("source", perm[: self.n_points]), ("target", perm[self.n_points : 2 * self.n_points])):
            R = rotation_by_protocol(180.0, rng)
            poses.append(R)
            cloud = pts[idx] + self.noise * rng.normal(size=(self.n_points, 3))
            out.update({f"{side}_{k}": v for k, v in _frame(cloud, np.zeros((0, 3)), R).items() if k != "queries"})
        out["rotation"] = torch.from_numpy(poses[1] @ poses[0].T).float()
        return out


class EpochBatches(torch.utils.data.Sampler):
    """An endless, resumable batch sampler: epoch ``e`` is a ``(seed, e)``-seeded permutation cut
    into full batches; each yields ``[(e, index), ...]``. Under DDP, rank ``r`` of ``w`` takes
    batches ``r, r + w, ...``. ``start`` skips that many of this rank's batches (resume)."""

    def __init__(self, n: int, batch_size: int, *, seed: int = 0, rank: int = 0, world: int = 1, start: int = 0) -> None:
        self.per_epoch = (n // batch_size) // world
        if self.per_epoch < 1:
            raise InputError(f"{n} samples make no full batch of {batch_size} for each of {world} process(es)")
        self.n, self.batch_size, self.seed, self.rank, self.world, self.start = n, batch_size, seed, rank, world, start

    def __iter__(self):
        b = self.start
        while True:
            epoch, offset = divmod(b, self.per_epoch)
            perm = np.random.default_rng([self.seed, epoch]).permutation(self.n)
            j = (offset * self.world + self.rank) * self.batch_size
            yield [(epoch, int(i)) for i in perm[j : j + self.batch_size]]
            b += 1

    def __len__(self) -> int:  # one epoch; the iterator itself is endless
        return self.per_epoch


class RandomCounts:
    """Collate that cuts the named point tensors to one random count per batch and key.

    ``RandomCounts({"source_points": (400, 1200), "target_points": (400, 1200)})``: the count is
    drawn from the batch's sample indices, so it is reproducible with any number of workers.
    Points come shuffled from the datasets, so a prefix is a uniform subsample; the kept prefix is
    normalised again (and its ``queries``, ``centroid`` and ``scale`` updated), as at inference.
    ``shared=True`` draws one count for all keys (both clouds of a pair at one density, as
    ``register`` samples them); the ranges must then be equal.
    """

    def __init__(self, ranges: dict[str, tuple[int, int]], seed: int = 0, *, shared: bool = False) -> None:
        for key, (lo, hi) in ranges.items():
            if not 1 <= lo <= hi:
                raise InputError(f"bad point-count range for {key}: {(lo, hi)}")
        if shared and len(set(ranges.values())) > 1:
            raise InputError(f"shared counts need one range for every key, got {ranges}")
        self.ranges, self.seed, self.shared = ranges, seed, shared

    def __call__(self, samples: Sequence[dict[str, torch.Tensor]]) -> dict[str, torch.Tensor]:
        batch = torch.utils.data.default_collate(list(samples))
        rng = np.random.default_rng([self.seed, *batch["epoch"].tolist(), *batch["index"].tolist()])
        n = None
        for key, (lo, hi) in self.ranges.items():
            if n is None or not self.shared:
                n = int(rng.integers(lo, hi + 1))
            if n > batch[key].shape[1]:
                raise InputError(f"{key}: asked for {n} points, samples hold {batch[key].shape[1]}")
            _renormalize(batch, key.removesuffix("points"), n)
        return batch


def _renormalize(batch: dict[str, torch.Tensor], side: str, n: int) -> None:
    """Keep ``n`` points of ``{side}points`` and re-apply the inference normalisation to them."""
    pts = batch[f"{side}points"][:, :n]  # [B, n, 3]
    c = pts.mean(dim=1, keepdim=True)  # [B, 1, 3]
    s = (pts - c).square().sum(dim=-1).mean(dim=1).sqrt().view(-1, 1, 1) / CANONICAL_RMS_RADIUS  # [B, 1, 1]
    batch[f"{side}points"] = (pts - c) / s
    if f"{side}queries" in batch:
        batch[f"{side}queries"] = (batch[f"{side}queries"] - c) / s
        batch[f"{side}centroid"] = batch[f"{side}centroid"] + batch[f"{side}scale"].view(-1, 1) * c.squeeze(1)
        batch[f"{side}scale"] = batch[f"{side}scale"] * s.view(-1)


def make_loader(samples: Dataset, batch_size: int, *, workers: int = 2, shuffle: bool = True, seed: int = 0,
                collate: RandomCounts | None = None, drop_last: bool = True) -> DataLoader:
    """A DataLoader with ``workers`` processes and a seeded shuffle.

    Workers are not persistent: each epoch's workers get the dataset as it is then, so
    ``samples.set_epoch(e)`` before iterating takes effect with any number of workers.
    """
    return DataLoader(
        samples,
        batch_size=batch_size,
        shuffle=shuffle,
        num_workers=workers,
        generator=torch.Generator().manual_seed(seed),
        collate_fn=collate,
        drop_last=drop_last,
    )
