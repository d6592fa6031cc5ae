"""A learned judge of fit: which of many polished poses of a partial pair is the right one.

Every summary of one residual (trimmed means, fitness) prefers the pose that overlaps most, and on
partial pairs that is often a wrong flip (docs/benchmarks.md, "Partial objects: what a fit can
tell"). :func:`pose_features` describes a pose by more than that — how the distances are spread both
ways, whether the surfaces' normals agree where they meet, and whether the matched points form
coherent regions of each cloud (a right pose leaves one missing part unmatched; a wrong one leaves
patches) — and a small network fitted on ModelNet10's training shapes scores them (:class:`Judge`).
Every feature is rotation-invariant, so the choice stays equivariant.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..cloud import NearestNeighbours
from ..models.model import WEIGHTS_DIR

__all__ = ["pose_features", "point_residuals", "FEATURES", "Judge", "PairGeometry", "shipped_judge"]

#: Distances (in target point spacings) at which the shares of points within them are features.
DISTANCE_EDGES = (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0)
#: Points whose nearest neighbour in the other cloud lies within this many spacings are matched.
MATCHED = 2.0
#: Neighbours per point in each cloud's own graph (the coherence of the matched regions).
GRAPH_NEIGHBOURS = 8
#: Normals agree where their |cosine| exceeds this.
NORMALS_AGREE = 0.9

_DIRECTIONS = ("forward", "backward")
#: The features' names, in :func:`pose_features`' column order.
FEATURES = tuple(
    [f"{d} {kind} ≤ {e:g}" for d in _DIRECTIONS for kind in ("distance", "point-to-plane") for e in DISTANCE_EDGES]
    + [f"{d} {kind}" for d in _DIRECTIONS for kind in ("normal |cos| of matched", "normals agreeing among matched",
                                                       "matched edges to unmatched")]
)


@dataclass(frozen=True)
class PairGeometry:
    """What :func:`pose_features` needs of a pair once: both clouds ``[N, 3]``, ``[M, 3]``, their unit
    normals, the target's point spacing, trees and each cloud's own neighbour graph."""

    source: np.ndarray
    target: np.ndarray
    source_normals: np.ndarray
    target_normals: np.ndarray
    spacing: float
    trees: tuple[NearestNeighbours, NearestNeighbours]
    graphs: tuple[np.ndarray, np.ndarray]  # [N, k], [M, k]: each point's neighbours in its own cloud

    @classmethod
    def of(cls, source: np.ndarray, target: np.ndarray, source_normals: np.ndarray, target_normals: np.ndarray,
           spacing: float) -> PairGeometry:
        trees = (NearestNeighbours(source), NearestNeighbours(target))
        graphs = tuple(tree.query(c, k=min(GRAPH_NEIGHBOURS + 1, len(c)))[1].reshape(len(c), -1)[:, 1:]
                       for tree, c in zip(trees, (source, target)))
        return cls(source, target, source_normals, target_normals, spacing, trees, graphs)


def pose_features(pair: PairGeometry, rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """Per pose ``[K, len(FEATURES)]`` of ``target ≈ source @ R.T + t`` (``[K, 3, 3]``, ``[K, 3]``).

    >>> rng = np.random.default_rng(0); pts = rng.normal(size=(200, 3)); n = pts / np.linalg.norm(pts, axis=1, keepdims=True)
    >>> g = PairGeometry.of(pts, pts + 1.0, n, n, 0.1)
    >>> f = pose_features(g, np.eye(3)[None], np.ones((1, 3)))
    >>> f.shape, bool(f[0, 0] == 1.0)  # every point of an exact copy lies within half a spacing
    ((1, 34), True)
    """
    ways = point_residuals(pair, rotations, translations)
    forward, backward = _summaries(pair, *ways[0], other=1), _summaries(pair, *ways[1], other=0)
    return np.concatenate([forward[0], backward[0], forward[1], backward[1]], axis=1)


def point_residuals(pair: PairGeometry, rotations: np.ndarray, translations: np.ndarray) -> tuple[tuple[np.ndarray, ...], ...]:
    """Each point's residuals under every pose, both ways (the source moved onto the target, then the target
    moved back onto the source): per way ``(distance, point-to-plane distance, normals' |cos|)``, each ``[K, N]``,
    distances in target spacings, to the nearest point of the other cloud."""
    R = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    t = np.asarray(translations, dtype=np.float64).reshape(-1, 3)
    Rt = R.transpose(0, 2, 1)  # batched matmuls, not einsum: ~10x faster
    return (_one_way(pair.source @ Rt + t[:, None], pair.source_normals @ Rt, pair, 1),
            _one_way((pair.target[None] - t[:, None]) @ R, pair.target_normals @ R, pair, 0))


def _one_way(points: np.ndarray, normals: np.ndarray, pair: PairGeometry, other: int) -> tuple[np.ndarray, ...]:
    """One cloud's points and normals ``[K, N, 3]`` moved into cloud ``other``'s frame: their residuals there."""
    k, n = points.shape[:2]
    into, into_normals = (pair.source, pair.source_normals) if other == 0 else (pair.target, pair.target_normals)
    d, i = pair.trees[other].query(points.reshape(-1, 3))
    d, i = d.reshape(k, n) / pair.spacing, i.reshape(k, n)
    plane = np.abs(((points - into[i]) * into_normals[i]).sum(axis=2)) / pair.spacing
    return d, plane, np.abs((normals * into_normals[i]).sum(axis=2))


def _summaries(pair: PairGeometry, d: np.ndarray, plane: np.ndarray, cos: np.ndarray, *, other: int) -> tuple[np.ndarray, np.ndarray]:
    """One direction's features of ``K`` poses from its residuals (moved into cloud ``other``): the distance
    shares ``[K, 14]`` and the matched points' ``[K, 3]``."""
    k = len(d)
    edges = np.asarray(DISTANCE_EDGES)
    shares = np.concatenate([(d[..., None] <= edges).mean(axis=1), (plane[..., None] <= edges).mean(axis=1)], axis=1)
    matched = d <= MATCHED
    count = matched.sum(axis=1)
    mean_cos = np.divide((cos * matched).sum(axis=1), count, out=np.zeros(k), where=count > 0)
    agreeing = np.divide(((cos > NORMALS_AGREE) & matched).sum(axis=1), count, out=np.zeros(k), where=count > 0)
    graph = pair.graphs[1 - other]
    crossing = (matched[:, :, None] != matched[:, graph]).mean(axis=(1, 2)) if graph.shape[1] else np.zeros(k)
    return shares, np.stack([mean_cos, agreeing, crossing], axis=1)


@dataclass(frozen=True)
class Judge:
    """A small network over :func:`pose_features` (and their differences to the pair's largest value of each):
    a score per pose, higher is better. Fitted by ``benchmarks/judge_fit.py``; weights as ``.npz``."""

    layers: tuple[tuple[np.ndarray, np.ndarray], ...]  # (weight [in, out], bias [out]) each; ReLU between
    mean: np.ndarray
    scale: np.ndarray

    @classmethod
    def load(cls, path: str | Path) -> Judge:
        with np.load(path) as z:
            n = sum(1 for k in z.files if k[:1] == "w" and k[1:].isdigit())
            judge = cls(tuple((z[f"w{i}"], z[f"b{i}"]) for i in range(n)), z["mean"], z["scale"])
        width = 2 * len(FEATURES)
        if n == 0 or judge.mean.shape != (width,) or judge.layers[0][0].shape[0] != width or judge.layers[-1][0].shape[1] != 1:
            raise ValueError(f"{path}: not a judge of today's {len(FEATURES)} pose features (refit: benchmarks/judge_fit.py)")
        return judge

    def save(self, path: str | Path, **meta: str) -> None:
        arrays = {f"w{i}": w for i, (w, _) in enumerate(self.layers)} | {f"b{i}": b for i, (_, b) in enumerate(self.layers)}
        np.savez(path, mean=self.mean, scale=self.scale, **arrays, **{k: np.array(v) for k, v in meta.items()})

    def scores(self, features: np.ndarray) -> np.ndarray:
        """``[K]`` scores of one pair's poses ``[K, len(FEATURES)]``."""
        return self.network(judge_inputs(features))

    def network(self, inputs: np.ndarray) -> np.ndarray:
        """``[K]`` scores of :func:`judge_inputs` ``[K, 2 len(FEATURES)]``."""
        h = (inputs - self.mean) / self.scale
        for i, (w, b) in enumerate(self.layers):
            h = h @ w + b
            if i < len(self.layers) - 1:
                h = np.maximum(h, 0.0)
        return h[:, 0]


@functools.cache
def shipped_judge() -> Judge:
    """The judge shipped in ``equivreg/weights/judge.npz`` (its card: ``judge.md`` beside it)."""
    return Judge.load(WEIGHTS_DIR / "judge.npz")


def judge_inputs(features: np.ndarray) -> np.ndarray:
    """The judge's inputs of one pair's poses: the features and their differences to the pair's largest."""
    if not len(features):
        return np.zeros((0, 2 * features.shape[1]))
    return np.concatenate([features, features - features.max(axis=0)], axis=1)
