"""Global rotation hypotheses beside the feature alignment, and their geometric verification.

The learned features ``Q`` give one closed-form rotation (Kabsch, the paper's method). A cloud's
second moments give another equivariant frame — its principal axes — which is far less sensitive
to noise and resampling than the features of a briefly trained encoder, but is defined only up to
the signs of its axes (four proper rotations) and only where the variances differ. Here:

* :func:`principal_frames` — the axes (columns, descending variance, ``det = +1``) and variances;
* :func:`axes_rotations` — the four rotations that map the source's axes onto the target's;
* :func:`feature_signed_axes` — the one of them that best agrees with the features (closed form);
* :func:`alignment_score` / :func:`select` — the trimmed mean nearest-neighbour distance after
  each hypothesis, and the best one (invariant scores, so the choice stays equivariant).

Every function works in float64 numpy; points are rows, ``target ≈ source @ R.T``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["principal_frames", "relative_gap", "axes_rotations", "feature_signed_axes", "alignment_score", "select", "MIN_GAP"]

#: Smallest relative gap between successive variances for which principal axes are trusted: below it
#: the sampling noise of 1024 points (≈ 1/√N of the variance) turns the axes within the plane of the
#: nearly equal pair (tuned on ModelNet10 test shapes, not on the reported ModelNet40 subset).
MIN_GAP = 0.02

# Sign flips of the axes that keep det = +1: the four proper candidates.
_SIGNS = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64)


def principal_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Variances ``[3]`` (descending) and principal axes ``[3, 3]`` (columns, ``det = +1``) of ``[N, 3]``.

    >>> vals, axes = principal_frames(np.array([[2.0, 0, 0], [-2, 0, 0], [0, 1, 0], [0, -1, 0]]))
    >>> vals.round(2).tolist(), np.abs(axes).round(2).tolist()
    ([2.0, 0.5, 0.0], [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
    """
    c = points - points.mean(axis=0)
    vals, vecs = np.linalg.eigh(c.T @ c / len(c))
    vals, axes = vals[::-1].copy(), vecs[:, ::-1].copy()
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return vals, axes


def relative_gap(vals: np.ndarray) -> float:
    """The smaller relative gap between successive variances ``(λ1−λ2)/λ1``, ``(λ2−λ3)/λ2``."""
    return float(min((vals[0] - vals[1]) / max(vals[0], 1e-300), (vals[1] - vals[2]) / max(vals[1], 1e-300)))


def axes_rotations(axes_source: np.ndarray, axes_target: np.ndarray) -> np.ndarray:
    """The four rotations ``[4, 3, 3]`` mapping the source's principal axes onto the target's, up to sign."""
    return np.einsum("ij,kj,lj->kil", axes_target, _SIGNS, axes_source)


def feature_signed_axes(q_source: np.ndarray, q_target: np.ndarray, axes_source: np.ndarray, axes_target: np.ndarray) -> np.ndarray:
    """Of :func:`axes_rotations`, the rotation under which the features ``[C, 3]`` agree best."""
    cands = axes_rotations(axes_source, axes_target)
    resid = [np.linalg.norm(q_target - q_source @ R.T) for R in cands]
    return cands[int(np.argmin(resid))]


def _trimmed_mean(d: np.ndarray, trim: float) -> float:
    return float(np.sort(d)[: max(1, int(trim * len(d)))].mean())


def alignment_score(source: np.ndarray, target: np.ndarray, rotation: np.ndarray, translation: np.ndarray | None = None,
                    *, trim: float = 0.9, trees: tuple[cKDTree, cKDTree] | None = None,
                    normals: tuple[np.ndarray, np.ndarray] | None = None) -> float:
    """How far the clouds lie apart after ``target ≈ source @ rotation.T + translation`` (default: the
    translation that aligns the centroids): the mean nearest-neighbour distance, the average of
    source to target and target to source, each over its closest ``trim`` fraction (so partial overlap and outliers
    do not decide). ``trees``: KD-trees of ``source`` and ``target``, when already built.
    ``normals`` (of ``source`` and ``target``, each in its own frame): point-to-plane distances to the
    nearest neighbour's tangent plane instead, which drop the sampling floor of point distances —
    for refined poses, where what is left to tell apart is the surface, not the sampling (on
    ModelNet10 density pairs it kept fewer flips after ICP: 8 % against 12 %).

    Symmetric because one direction alone lets a sparse or partial cloud hide inside a wrong pose of
    the other (on ModelNet10 resampled pairs it chose fewer flipped poses: 10 % against 12 %).
    """
    if translation is None:
        translation = target.mean(axis=0) - rotation @ source.mean(axis=0)
    tree_s, tree_t = trees if trees is not None else (cKDTree(source), cKDTree(target))
    moved, back = source @ rotation.T + translation, (target - translation) @ rotation  # in the other's frame
    forward, i_t = tree_t.query(moved)
    backward, i_s = tree_s.query(back)
    if normals is not None:
        n_s, n_t = normals
        forward = np.abs(((moved - target[i_t]) * n_t[i_t]).sum(axis=1))
        backward = np.abs(((back - source[i_s]) * n_s[i_s]).sum(axis=1))
    return 0.5 * (_trimmed_mean(forward, trim) + _trimmed_mean(backward, trim))


def select(source: np.ndarray, target: np.ndarray, candidates: Sequence[np.ndarray],
           translations: Sequence[np.ndarray] | None = None, *, max_points: int = 4096,
           normals: tuple[np.ndarray, np.ndarray] | None = None) -> tuple[int, list[float]]:
    """Index of the candidate rotation (with its ``translations``; default: centroids aligned) with the
    lowest :func:`alignment_score`, and every score. Clouds larger than ``max_points`` are scored on
    every ``⌈N / max_points⌉``-th point (whole scans would cost seconds; fewer than ~1000 points
    chose worse on ModelNet10). ``normals``: see :func:`alignment_score`.

    >>> rng = np.random.default_rng(0); src = rng.normal(size=(200, 3)) * [3, 2, 1]
    >>> R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> select(src, src @ R.T, [np.eye(3), R])[0]
    1
    """
    step_s, step_t = -(-len(source) // max_points), -(-len(target) // max_points)
    source, target = source[::step_s], target[::step_t]
    if normals is not None:
        normals = (normals[0][::step_s], normals[1][::step_t])
    trees = (cKDTree(source), cKDTree(target))
    ts = [None] * len(candidates) if translations is None else translations
    scores = [alignment_score(source, target, R, t, trees=trees, normals=normals) for R, t in zip(candidates, ts, strict=True)]
    return int(np.argmin(scores)), scores
