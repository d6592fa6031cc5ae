"""Global rotation hypotheses beside the feature alignment, and their geometric verification.

The learned features ``Q`` give one closed-form rotation (Kabsch, the paper's method). A cloud's
second moments give another equivariant frame — its principal axes — which is far less sensitive
to noise and resampling than the features of a briefly trained encoder, but is defined only up to
the signs of its axes (four proper rotations) and only where the variances differ. Here:

* :func:`principal_frames` — the axes (columns, descending variance, ``det = +1``) and variances;
* :func:`axes_rotations` — the four rotations that map the source's axes onto the target's;
* :func:`frame_rotations` — those, or, where two variances are close (the axes in their plane are
  then set by the sampling), the frame spun about its third axis (:data:`SPINS` steps, flipped too);
* :func:`search_rotations` — 128 rotations between the frames spread over all rotations (a global
  search, for partial scans whose frames and features both miss);
* :func:`feature_signed_axes` — the one of them that best agrees with the features (closed form);
* :func:`alignment_score` / :func:`select` — the trimmed mean nearest-neighbour distance after
  each hypothesis, and the best one (invariant scores, so the choice stays equivariant);
* :func:`polish` — a few point-to-plane ICP steps for every hypothesis at once, so that a nearly
  right hypothesis (the axes of a shape whose variances are close are off by 10–25°) is scored at
  its converged fit, not beside a flip that happens to fit better unrefined;
* :func:`verify` — the whole check: (polish,) then :func:`rank`: score, keep the best, say how
  unique it is; on a poor fit, the same for its ``widen`` rotations too (the search), all ranked together.

Every function works in float64 numpy; points are rows, ``target ≈ source @ R.T``.
"""

from __future__ import annotations

import dataclasses
import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

from .geometry import rotation_error_deg

__all__ = ["principal_frames", "relative_gap", "scored_points", "axes_rotations", "frame_rotations", "search_rotations", "feature_signed_axes", "alignment_score", "select",
           "polish", "verify", "rank", "Verified", "Refiner", "MIN_GAP", "SPIN_GAP", "SPINS", "SEARCH_BASES", "SEARCH_FIT", "POLISH_STEPS", "DISTINCT_DEG", "TIE_RATIO", "AMBIGUOUS_RATIO"]

#: Smallest relative gap between successive variances for which principal axes are trusted: below it
#: the sampling noise of 1024 points (≈ 1/√N of the variance) turns the axes within the plane of the
#: nearly equal pair (tuned on ModelNet10 test shapes, not on the reported ModelNet40 subset).
MIN_GAP = 0.02

#: :func:`frame_rotations`: below this relative gap between two successive variances (in either cloud),
#: the frame is spun about the third axis in :data:`SPINS` steps of 30° (polishing recovers the
#: rest) instead of trusting the pair's axes. With ``register``'s defaults, together with verifying
#: the denser cloud of a pair at its own count, on ModelNet10 test shapes (``equivreg benchmark
#: modelnet-density --dataset modelnet10 --limit 120 --methods equivreg``, the mean of its seven
#: columns, 833 pairs): densities 17.4° → 16.5°, resampling 16.6° → 14.4°, noise 0.84° → 0.49°. On
#: the ModelNet40 subset's 126 shapes outside the reported 30 (at 180°, a script outside the repo)
#: resampling 24.9° → 20.3°, densities 23.0° → 21.4°; 8 or 16 steps did no better there.
SPIN_GAP = 0.2
SPINS = 12

#: :func:`search_rotations`: base rotations (each in 16 sign variants: 128 hypotheses).
SEARCH_BASES = 8

#: :func:`verify` adds its ``widen`` rotations (``register``'s ``align="verify"``:
#: :func:`search_rotations`) when the kept polished fit exceeds this many of the target's point
#: spacings (``refine.point_spacing`` of the scored points): the fit is poor, as on partial scans
#: (calibrated with ``points=1024``).
#: On the results page's data at 180° (60 shapes or fragment pairs per suite, 19 7-Scenes frames; a
#: scratch script) the kept fits of ModelNet40 pairs (densities, resampling, right or flipped) and of
#: 7-Scenes partial frames were at most 0.36 spacings; of 3DMatch fragments 0.9–1.9 when right and
#: 1.4–4.2 when wrong.
SEARCH_FIT = 0.6

#: Point-to-plane steps of :func:`polish` in :func:`verify` (its prototype, on ModelNet10 resampled pairs at 180°,
#: 120 test shapes: mean error 31.6° unpolished, 14.6° after 3 steps, 9.0° after 5, 10.3° after 10).
POLISH_STEPS = 5

#: Poses this far apart (degrees) count as different answers for :attr:`Verified.runner_up`.
DISTINCT_DEG = 10.0

#: Polished poses whose point-to-plane fits are within this ratio of the best are tied, and
#: :func:`verify` keeps the one with the best point-distance fit among them. Surfaces cannot tell a
#: symmetric shape's poses apart; identical samples can (a re-observed cloud, noisy copies): on the
#: noisy copies of a bottle turned 174° about its axis the fits were 0.00601 (turned) and 0.00607
#: (true) point-to-plane, but 0.0146 against 0.0133 in point distance. On ModelNet10 test shapes
#: (0° and 180°, 238 pairs each) noise 1.23° → 0.52° mean, resampling 14.2° → 13.5°, densities 18.9° → 21.1°.
TIE_RATIO = 0.97

#: A runner-up fit ratio from which the kept pose counts as ambiguous (another pose fits nearly as
#: well). When it was chosen (before :func:`frame_rotations`; README has today's figures), on
#: ModelNet10 resampled pairs at 180° (120 test shapes) it flagged 8 of the 10 poses off by
#: more than 10° and 8 of the 109 right ones; the mean error of the unflagged pairs was 2.4°.
AMBIGUOUS_RATIO = 0.9

# After this many steps, poses whose trimmed mean distance exceeds the best one's by this factor
# stop being refined (they cannot win; on ModelNet10 resampled pairs no result changed, and
# verification took 23 instead of 31 ms per pair).
_PRUNE_AFTER, _PRUNE_RATIO = 1, 1.5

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
    return float(min(_gaps(vals)))


def _gaps(vals: np.ndarray) -> tuple[float, float]:
    """The relative gaps ``(λ1−λ2)/λ1`` and ``(λ2−λ3)/λ2`` of descending variances ``[3]``."""
    return (vals[0] - vals[1]) / max(vals[0], 1e-300), (vals[1] - vals[2]) / max(vals[1], 1e-300)


def axes_rotations(axes_source: np.ndarray, axes_target: np.ndarray) -> np.ndarray:
    """The four rotations ``[4, 3, 3]`` mapping the source's principal axes onto the target's, up to sign."""
    return np.einsum("ij,kj,lj->kil", axes_target, _SIGNS, axes_source)


def frame_rotations(vals_source: np.ndarray, axes_source: np.ndarray, vals_target: np.ndarray, axes_target: np.ndarray, *,
                    spin_gap: float = SPIN_GAP, spins: int = SPINS) -> np.ndarray:
    """The rotations ``[K, 3, 3]`` that map the source's principal frame onto the target's.

    The four sign choices of :func:`axes_rotations`, unless a successive pair of variances is
    within ``spin_gap`` (relative, in either cloud): the axes of that pair are then unreliable, and
    the frame is turned about the third axis in ``spins`` equal steps, each also flipped about a
    second axis (``2 · spins`` rotations, the four sign choices among them). ``spins`` must be even:
    then flipping the signs of either frame's axes only reorders the set (equivariant). The closer
    pair of either cloud decides the axis; for nearly round clouds (both gaps small) or partial scans
    whose frames disagree, ``align="search"`` (:func:`search_rotations`) is the wider net.

    >>> P = np.random.default_rng(0).normal(size=(500, 3)) * [3.0, 1.0, 1.01]  # two close variances
    >>> (vs, As), (vt, At) = principal_frames(P), principal_frames(P @ Rotation.from_rotvec([0.3, 2.0, -1.0]).as_matrix().T)
    >>> frame_rotations(vs, As, vt, At).shape, frame_rotations(vs, As, vt, At, spin_gap=0.0).shape
    ((24, 3, 3), (4, 3, 3))
    """
    if spins < 2 or spins % 2:
        raise ValueError(f"spins must be even and >= 2 (equivariance), got {spins}")
    gaps = np.minimum(_gaps(vals_source), _gaps(vals_target))  # per successive pair, the closer of the clouds
    if min(gaps) >= spin_gap:
        return axes_rotations(axes_source, axes_target)
    axis = 2 if gaps[0] < gaps[1] else 0  # the distinct one: the nearly equal pair spans the other two
    turns = Rotation.from_rotvec(np.outer(np.arange(spins) * (2 * np.pi / spins), np.eye(3)[axis])).as_matrix()  # [S, 3, 3]
    flip = np.diag(np.where(np.arange(3) == (axis + 1) % 3, 1.0, -1.0))  # 180° about the next axis
    return _between(axes_source, np.concatenate([turns, turns @ flip]), axes_target)  # [2S, 3, 3]


def search_rotations(axes_source: np.ndarray, axes_target: np.ndarray, bases: int = SEARCH_BASES) -> np.ndarray:
    """A spread of ``16 · bases`` rotations ``[K, 3, 3]`` between the principal frames, for a global search.

    In frame coordinates: ``bases`` fixed rotations ``G``, each as ``D₁ G D₂`` for every pair of the
    four proper sign matrices ``D``; mapped as ``A_t D₁ G D₂ A_sᵀ``. Flipping the sign of two axes of
    either frame only permutes the set, so the set rotates with the clouds (equivariant) although each
    axis' sign is arbitrary. The bases are chosen farthest-first from 4000 seeded uniform rotations,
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
    pool = Rotation.random(4000, random_state=0).as_matrix()  # [P, 3, 3]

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


def scored_points(cloud: np.ndarray, max_points: int = 4096) -> np.ndarray:
    """The points of ``cloud`` ``[N, 3]`` that :func:`select` and :func:`verify` score it on: every
    ``⌈N / max_points⌉``-th one.

    >>> len(scored_points(np.zeros((10_000, 3)))), len(scored_points(np.zeros((100, 3))))
    (3334, 100)
    """
    return _strided(cloud, len(cloud), max_points)


def _strided(rows: np.ndarray, n: int, max_points: int) -> np.ndarray:
    """Every ``⌈n / max_points⌉``-th row (``n``: the cloud's size, the rows may be its normals)."""
    return rows[:: -(-n // max_points)]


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
    if normals is not None:
        normals = (_strided(normals[0], len(source), max_points), _strided(normals[1], len(target), max_points))
    source, target = scored_points(source, max_points), scored_points(target, max_points)
    trees = (cKDTree(source), cKDTree(target))
    ts = [None] * len(candidates) if translations is None else translations
    scores = [alignment_score(source, target, R, t, trees=trees, normals=normals) for R, t in zip(candidates, ts, strict=True)]
    return int(np.argmin(scores)), scores


def polish(source: np.ndarray, target: np.ndarray, rotations: np.ndarray, *,
           target_normals: np.ndarray, steps: int = POLISH_STEPS, trim: float = 0.9) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` Gauss-Newton steps of trimmed point-to-plane ICP for ``K`` poses at once.

    ``rotations`` ``[K, 3, 3]``, each started with the centroids aligned; each step
    matches every moved source point to its nearest target point, keeps the closest ``trim``
    fraction and solves the linearised point-to-plane least squares (about the target's centroid,
    so the result is equivariant to rotating and shifting either cloud). Returns the refined
    ``[K, 3, 3]`` rotations and ``[K, 3]`` translations, ``target ≈ source @ R.T + t``.

    >>> from equivreg.refine import estimate_normals
    >>> d = np.random.default_rng(0).normal(size=(2000, 3)); P = d / np.linalg.norm(d, axis=1, keepdims=True) * [3, 2, 1]
    >>> R0 = Rotation.from_rotvec([[0.2, 0.0, 0.0], [0.0, 0.0, 3.0]]).as_matrix()  # 11° and 172° off the truth (I)
    >>> R, t = polish(P, P + 1.0, R0, target_normals=estimate_normals(P))
    >>> angle = np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec(), axis=1))  # off the truth, after
    >>> bool(angle[0] < 1e-6 and np.allclose(t[0], 1.0)), bool(angle[1] > 170.0)  # local: the second stays flipped
    (True, True)
    """
    rotations = np.array(rotations, dtype=np.float64)  # [K, 3, 3], a copy: refined in place
    centre = target.mean(axis=0)
    tgt = target - centre  # [M, 3], centred: the linearisation's origin
    shift = -np.einsum("kij,j->ki", rotations, source.mean(axis=0))  # [K, 3], in centred coordinates
    tree = cKDTree(tgt)
    n = len(source)
    keep = max(1, int(trim * n))
    active = np.arange(len(rotations))  # the poses still refined
    for i in range(steps):
        rot, k = rotations[active], len(active)
        moved = np.einsum("kij,nj->kni", rot, source) + shift[active, None]  # [k, N, 3]
        dist, idx = tree.query(moved.reshape(-1, 3))
        dist, idx = dist.reshape(k, n), idx.reshape(k, n)
        near = dist <= np.partition(dist, keep - 1, axis=1)[:, keep - 1 : keep]  # [k, N] the trimmed matches
        if i == _PRUNE_AFTER and k > 1:  # poses already far worse than the best are left where they are
            fit = (dist * near).sum(axis=1) / near.sum(axis=1)
            good = fit <= _PRUNE_RATIO * fit.min()
            active, rot, moved, dist, idx, near, k = active[good], rot[good], moved[good], dist[good], idx[good], near[good], int(good.sum())
        normal = target_normals[idx]  # [k, N, 3]
        residual = ((tgt[idx] - moved) * normal).sum(axis=2) * near  # [k, N]
        jac = np.concatenate([np.cross(moved, normal), normal], axis=2) * near[..., None]  # [k, N, 6]: (ω, δ)
        hess = np.einsum("kni,knj->kij", jac, jac)  # [k, 6, 6]
        damp = 1e-9 * np.trace(hess, axis1=1, axis2=2)[:, None, None] * np.eye(6) + 1e-300 * np.eye(6)
        step = np.linalg.solve(hess + damp, np.einsum("kni,kn->ki", jac, residual)[..., None])[..., 0]  # [k, 6]
        turn = Rotation.from_rotvec(step[:, :3]).as_matrix()  # [k, 3, 3]
        rotations[active] = turn @ rot
        shift[active] = np.einsum("kij,kj->ki", turn, shift[active]) + step[:, 3:]
    return rotations, shift + centre


@dataclass(frozen=True)
class Verified:
    """The outcome of :func:`verify` / :func:`rank`: every (possibly polished) pose, the kept one and how unique it is."""

    rotations: np.ndarray  # [K, 3, 3]
    translations: np.ndarray  # [K, 3]
    scores: list[float]  # per pose: alignment_score (point-to-plane when polished)
    best: int  # the kept pose
    hypothesis: int  # the input rotation it came from
    #: ``(fit ratio, angle)`` of the best-fitting pose at least :data:`DISTINCT_DEG` from the kept
    #: one: ratio = kept fit / its fit, in ``(0, 1]`` (up to ``1 / TIE_RATIO`` when point
    #: distances broke a tie); near 1 means another pose fits as well (a symmetric shape: the
    #: rotation is ambiguous). ``None`` when every pose agrees with the kept one.
    runner_up: tuple[float, float] | None
    #: whether :func:`verify`'s ``widen`` rotations were polished and ranked too (a poor fit).
    widened: bool = False


#: A further refinement of poses: ``[K, 4, 4]`` (``target ≈ T·source``) to ``[K, 4, 4]``.
Refiner = Callable[[np.ndarray], np.ndarray]


def verify(source: np.ndarray, target: np.ndarray, rotations: Sequence[np.ndarray], *, steps: int = POLISH_STEPS,
           max_points: int = 4096, refine: Refiner | None = None, widen: np.ndarray | None = None) -> Verified:
    """Check the hypotheses ``rotations`` (centroids aligned) on two clouds and keep the best.

    With ``steps > 0`` every hypothesis is first refined by :func:`polish` and scored by
    point-to-plane distances (normals: :func:`equivreg.refine.estimate_normals`), point distances
    breaking ties (:data:`TIE_RATIO`); with ``steps=0`` the hypotheses are scored as they are, by
    point distances. ``refine`` (with ``steps > 0``; e.g. ICP on every point) refines the polished
    poses further, and the polished and refined poses are ranked together, so it cannot make the
    kept fit worse. ``widen`` (with ``steps > 0``; e.g. :func:`search_rotations`): more rotations
    ``[M, 3, 3]``, polished (and refined) and ranked with the rest only when even the kept fit
    exceeds :data:`SEARCH_FIT` of the target's point spacings (every hypothesis missed, as on a
    partial scan); :attr:`Verified.widened` says whether they were, and :attr:`Verified.hypothesis`
    counts them after ``rotations``. Clouds larger than ``max_points`` are used at every
    ``⌈N / max_points⌉``-th point (see :func:`select`).

    >>> rng = np.random.default_rng(0); src = rng.normal(size=(300, 3)) * [3, 2, 1]
    >>> R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> v = verify(src, src @ R.T + 1.0, [np.eye(3), R])
    >>> v.best, bool(np.allclose(v.rotations[v.best], R)), bool(np.allclose(v.translations[v.best], 1.0))
    (1, True, True)
    >>> d = rng.normal(size=(1000, 3)); egg = d / np.linalg.norm(d, axis=1, keepdims=True) * [3, 2, 1]
    >>> egg[:, 0] *= np.where(egg[:, 0] > 0, 2.0, 1.0)  # no symmetry maps x to −x
    >>> F = np.diag([-1.0, -1.0, 1.0])  # 180° about z
    >>> v = verify(egg, egg @ F.T, [np.eye(3)], widen=np.stack([np.eye(3), F]))  # I misses: widened
    >>> v.widened, v.hypothesis, bool(np.allclose(v.rotations[v.best], F))  # the second of widen (index 1 + 1)
    (True, 2, True)
    >>> verify(egg, egg @ F.T, [F], widen=np.stack([np.eye(3), F])).widened  # F fits: widen is not needed
    False
    """
    rotations = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    src, tgt = scored_points(source, max_points), scored_points(target, max_points)
    if steps <= 0:
        if refine is not None or widen is not None:
            raise ValueError("refine and widen need polished poses (steps > 0)")
        translations = target.mean(axis=0) - np.einsum("kij,j->ki", rotations, source.mean(axis=0))
        return rank(src, tgt, rotations, translations, max_points=max_points)
    from .refine import estimate_normals, point_spacing

    normals = (estimate_normals(src), estimate_normals(tgt))

    def prepared(rots: np.ndarray, first: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The polished (and refined) poses of ``rots`` ``[k, 3, 3]``, ``[k, 3]``, and the input each came from."""
        R, t = polish(src, tgt, rots, target_normals=normals[1], steps=steps)
        origin = first + np.arange(len(rots))
        if refine is not None:
            poses = np.tile(np.eye(4), (len(rots), 1, 1))  # [k, 4, 4]
            poses[:, :3, :3], poses[:, :3, 3] = R, t
            refined = refine(poses)
            R, t, origin = np.r_[R, refined[:, :3, :3]], np.r_[t, refined[:, :3, 3]], np.r_[origin, origin]
        return R, t, origin

    R, t, origin = prepared(rotations, 0)
    ranked = rank(src, tgt, R, t, normals=normals, max_points=max_points)
    widened = widen is not None and len(widen) > 0 and ranked.scores[ranked.best] > SEARCH_FIT * point_spacing(tgt)
    if widened:  # a poor fit: the extra rotations too, ranked with the poses already polished
        R2, t2, origin2 = prepared(np.asarray(widen, dtype=np.float64).reshape(-1, 3, 3), len(rotations))
        R, t, origin = np.r_[R, R2], np.r_[t, t2], np.r_[origin, origin2]
        ranked = rank(src, tgt, R, t, normals=normals, max_points=max_points)
    return dataclasses.replace(ranked, hypothesis=int(origin[ranked.best]), widened=widened)


def rank(source: np.ndarray, target: np.ndarray, rotations: np.ndarray, translations: np.ndarray, *,
         normals: tuple[np.ndarray, np.ndarray] | None = None, max_points: int = 4096) -> Verified:
    """Score the poses ``[K, 3, 3]``, ``[K, 3]`` (:func:`select`; point-to-plane with ``normals``,
    point distances breaking ties within :data:`TIE_RATIO`), keep the best, find its runner-up."""
    rotations, translations = np.asarray(rotations, dtype=np.float64), np.asarray(translations, dtype=np.float64)
    best, scores = select(source, target, list(rotations), list(translations), max_points=max_points, normals=normals)
    # fits of exact copies are ~1e-16 of the size: below this floor they are equal, not ranked by rounding
    floor = 1e-9 * float(np.sqrt(((target - target.mean(axis=0)) ** 2).sum(axis=1).mean()))
    tied = [k for k, score in enumerate(scores) if score * TIE_RATIO <= scores[best] + floor]
    if normals is not None and len(tied) > 1:  # surfaces cannot tell these apart; the samples may
        _, point_scores = select(source, target, list(rotations[tied]), list(translations[tied]), max_points=max_points)
        best = tied[int(np.argmin(point_scores))]
    angles = rotation_error_deg(torch.from_numpy(rotations), torch.from_numpy(rotations[best]).expand(len(rotations), 3, 3)).tolist()
    others = [((scores[best] + floor) / (s + floor), angle) for s, angle in zip(scores, angles) if angle >= DISTINCT_DEG]
    return Verified(rotations, translations, scores, best, best, max(others) if others else None)
