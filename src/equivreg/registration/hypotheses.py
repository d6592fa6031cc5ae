"""Global rotation hypotheses: the feature alignment, the principal frames, a search over all rotations.

The learned features ``Q`` give one closed-form rotation (Kabsch, the paper's method). A cloud's
second moments give another equivariant frame — its principal axes (:func:`~equivreg.cloud.principal_frames`)
— far less sensitive to noise and resampling than the features of a briefly trained encoder, but
defined only up to the signs of its axes and only where the variances differ. Here:

* :func:`axes_rotations` — the four rotations that map the source's axes onto the target's;
* :func:`frame_rotations` — those, or, where two variances are close (:func:`frames_spun`), the frame spun about its third axis;
* :func:`search_rotations` — 128 rotations between the frames spread over all rotations;
* :func:`feature_signed_axes` — the one of the four that best agrees with the features;
* :func:`pair_hypotheses` — one pair's hypotheses for an :class:`~equivreg.registration.Align` mode.

All are equivariant: they rotate with the clouds, so the error does not depend on the start.
Points are rows, ``target ≈ source @ R.T``; float64 numpy throughout.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numpy as np
from scipy.spatial.transform import Rotation

from ..cloud import principal_frames, relative_gap, variance_gaps
from . import defaults
from .options import Align

__all__ = ["Hypotheses", "axes_rotations", "frames_spun", "frame_rotations", "search_rotations", "feature_signed_axes", "pair_hypotheses"]


class Hypotheses(NamedTuple):
    """One pair's global rotations ``[K, 3, 3]``, the family each came from, and whether descriptor poses
    are added on a poor fit (the polished :attr:`Align.VERIFY` and :attr:`Align.SEARCH`)."""

    rotations: np.ndarray
    names: list[str]
    descriptors: bool = False


# Sign flips of the axes that keep det = +1: the four proper candidates.
_SIGNS = np.array([[1, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=np.float64)


def axes_rotations(axes_source: np.ndarray, axes_target: np.ndarray) -> np.ndarray:
    """The four rotations ``[4, 3, 3]`` mapping the source's principal axes onto the target's, up to sign."""
    return np.einsum("ij,kj,lj->kil", axes_target, _SIGNS, axes_source)


def _closer_gaps(vals_source: np.ndarray, vals_target: np.ndarray) -> np.ndarray:
    """Per successive pair of variances ``[2]``, the closer (relative gap) of the two clouds'."""
    return np.minimum(variance_gaps(vals_source), variance_gaps(vals_target))


def frames_spun(vals_source: np.ndarray, vals_target: np.ndarray, spin_gap: float = defaults.SPIN_GAP) -> bool:
    """Whether two successive variances of either cloud lie within ``spin_gap`` (relative): the axes
    of that pair are unreliable, and :func:`frame_rotations` spins the frame instead of signing it."""
    return bool(min(_closer_gaps(vals_source, vals_target)) < spin_gap)


def frame_rotations(vals_source: np.ndarray, axes_source: np.ndarray, vals_target: np.ndarray, axes_target: np.ndarray, *,
                    spin_gap: float = defaults.SPIN_GAP, spins: int = defaults.SPINS) -> np.ndarray:
    """The rotations ``[K, 3, 3]`` that map the source's principal frame onto the target's.

    The four sign choices of :func:`axes_rotations`, unless a successive pair of variances is
    within ``spin_gap`` (relative, in either cloud): the axes of that pair are then unreliable, and
    the frame is turned about the third axis in ``spins`` equal steps, each also flipped about a
    second axis (``2 · spins`` rotations, the four sign choices among them). ``spins`` must be even:
    then flipping the signs of either frame's axes only reorders the set (equivariant). The closer
    pair of either cloud decides the axis; for nearly round clouds (both gaps small) or partial scans
    whose frames disagree, ``Align.SEARCH`` (:func:`search_rotations`) is the wider net.

    >>> P = np.random.default_rng(0).normal(size=(500, 3)) * [3.0, 1.0, 1.01]  # two close variances
    >>> (vs, As), (vt, At) = principal_frames(P), principal_frames(P @ Rotation.from_rotvec([0.3, 2.0, -1.0]).as_matrix().T)
    >>> frame_rotations(vs, As, vt, At).shape, frame_rotations(vs, As, vt, At, spin_gap=0.0).shape
    ((24, 3, 3), (4, 3, 3))
    """
    if spins < 2 or spins % 2:
        raise ValueError(f"spins must be even and >= 2 (equivariance), got {spins}")
    if not frames_spun(vals_source, vals_target, spin_gap):
        return axes_rotations(axes_source, axes_target)
    gaps = _closer_gaps(vals_source, vals_target)
    axis = 2 if gaps[0] < gaps[1] else 0  # the distinct one: the nearly equal pair spans the other two
    turns = Rotation.from_rotvec(np.outer(np.arange(spins) * (2 * np.pi / spins), np.eye(3)[axis])).as_matrix()  # [S, 3, 3]
    flip = np.diag(np.where(np.arange(3) == (axis + 1) % 3, 1.0, -1.0))  # 180° about the next axis
    return _between(axes_source, np.concatenate([turns, turns @ flip]), axes_target)  # [2S, 3, 3]


def search_rotations(axes_source: np.ndarray, axes_target: np.ndarray, bases: int = defaults.SEARCH_BASES) -> np.ndarray:
    """A spread of ``16 · bases`` rotations ``[K, 3, 3]`` between the principal frames, for a global search.

    In frame coordinates: ``bases`` fixed rotations ``G``, each as ``D₁ G D₂`` for every pair of the
    four proper sign matrices ``D``; mapped as ``A_t D₁ G D₂ A_sᵀ``. Flipping the sign of two axes of
    either frame only permutes the set, so the set rotates with the clouds (equivariant) although each
    axis' sign is arbitrary. The bases are chosen farthest-first from ``SEARCH_POOL`` seeded uniform rotations,
    so that the set covers all rotations evenly: for 8 bases every rotation lies within 46° of one
    (median 27°; 8 random bases left gaps of 75°), and polishing converges from there.

    >>> A = np.linalg.qr(np.random.default_rng(0).normal(size=(3, 3)))[0]; A[:, 2] *= np.linalg.det(A)
    >>> S, F = search_rotations(A, A), search_rotations(A @ np.diag([-1.0, -1, 1]), A)
    >>> S.shape, bool(np.abs(S[:, None] - F[None]).max(axis=(2, 3)).min(axis=1).max() < 1e-12)  # the same set
    ((128, 3, 3), True)
    """
    return _between(axes_source, _search_frames(bases), axes_target)


def _between(axes_source: np.ndarray, frames: np.ndarray, axes_target: np.ndarray) -> np.ndarray:
    """Rotations ``[K, 3, 3]`` in principal coordinates → world: ``A_t F A_sᵀ`` for each ``F``."""
    return np.einsum("ij,kjl,ml->kim", axes_target, frames, axes_source)


def _sign_orbits(g: np.ndarray) -> np.ndarray:
    """``[B, 3, 3]`` → ``[16B, 3, 3]``: ``D₁ G D₂`` for the four proper sign matrices ``D`` on each side."""
    signs = np.apply_along_axis(np.diag, 1, _SIGNS)  # [4, 3, 3]
    return np.einsum("aij,bjk,ckl->abcil", signs, g, signs).reshape(-1, 3, 3)


@functools.cache
def _search_frames(bases: int) -> np.ndarray:
    """The ``[16 · bases, 3, 3]`` frame-coordinate rotations of :func:`search_rotations` (bases farthest first)."""
    pool = Rotation.random(defaults.SEARCH_POOL, random_state=0).as_matrix()  # [P, 3, 3]

    def gap(g: np.ndarray) -> np.ndarray:  # [P]: angle (as 3 − trace) from each pool rotation to the orbits of g
        return 3.0 - np.einsum("pij,kij->pk", pool, _sign_orbits(g)).max(axis=1)

    chosen = [0]
    dist = gap(pool[:1])
    for _ in range(bases - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, gap(pool[chosen[-1:]]))
    return _sign_orbits(pool[chosen])


def feature_signed_axes(q_source: np.ndarray, q_target: np.ndarray, axes_source: np.ndarray, axes_target: np.ndarray) -> np.ndarray:
    """Of :func:`axes_rotations`, the rotation under which the features ``[C, 3]`` agree best."""
    cands = axes_rotations(axes_source, axes_target)
    resid = [np.linalg.norm(q_target - q_source @ R.T) for R in cands]
    return cands[int(np.argmin(resid))]


def pair_hypotheses(align: Align, feature_rotation: np.ndarray | None, q_source: np.ndarray | None, q_target: np.ndarray | None,
               frames_source: tuple[np.ndarray, np.ndarray] | None, frames_target: tuple[np.ndarray, np.ndarray] | None,
               *, polished: bool) -> Hypotheses:
    """The hypotheses of one pair: the feature rotation ``[3, 3]`` (Kabsch of ``Q``; ``None``: the features
    were not computed, :class:`~equivreg.registration.Features`) and, except for :attr:`Align.FEATURES`,
    those of the principal frames (``(variances, axes)`` of each cloud). ``polished``: whether the
    poses will be refined (the descriptor poses added on a poor fit need it)."""
    if feature_rotation is None and align in (Align.FEATURES, Align.AXES):
        raise ValueError(f"align={align.value!r} needs the feature rotation")
    rotations, names = ([], []) if feature_rotation is None else ([feature_rotation], ["features"])
    if align is Align.FEATURES:
        return Hypotheses(np.stack(rotations), names)
    (vals_s, axes_s), (vals_t, axes_t) = frames_source, frames_target
    if align is Align.AXES:
        if min(relative_gap(vals_s), relative_gap(vals_t)) >= defaults.MIN_GAP:
            rotations, names = [feature_signed_axes(q_source, q_target, axes_s, axes_t)], ["axes"]
        return Hypotheses(np.stack(rotations), names)
    frame = list(frame_rotations(vals_s, axes_s, vals_t, axes_t))
    rotations, names = rotations + frame, names + ["axes"] * len(frame)
    if align is Align.SEARCH:
        spread = search_rotations(axes_s, axes_t)
        return Hypotheses(np.stack(rotations + list(spread)), names + ["search"] * len(spread), polished)
    return Hypotheses(np.stack(rotations), names, polished)
