"""Local refinement of global estimates: a batched point-to-plane polish of many poses at once, and
ICP on (up to ``ICP_POINTS`` of) every point (small_gicp: multi-threaded C++).

Both take starting poses and return refined ones; neither decides which pose is right (that is
:mod:`~equivreg.registration.scoring`'s).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from scipy.spatial.transform import Rotation

from ..cloud import NearestNeighbours, point_spacing
from . import defaults
from .scoring import strided

__all__ = ["Refiner", "polish", "icp", "refine_icp", "poses"]

#: A further refinement of poses: ``[K, 4, 4]`` (``target ≈ T·source``) to ``[K, 4, 4]``.
Refiner = Callable[[np.ndarray], np.ndarray]


def poses(rotations: np.ndarray, translations: np.ndarray) -> np.ndarray:
    """``[K, 4, 4]`` homogeneous transforms of ``[K, 3, 3]`` rotations and ``[K, 3]`` translations."""
    T = np.tile(np.eye(4), (len(rotations), 1, 1))
    T[:, :3, :3], T[:, :3, 3] = rotations, translations
    return T


def polish(source: np.ndarray, target: np.ndarray, rotations: np.ndarray, *, target_normals: np.ndarray,
           translations: np.ndarray | None = None, steps: int = defaults.POLISH_STEPS,
           trim: float = defaults.TRIM, spacing: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """``steps`` Gauss-Newton steps of trimmed point-to-plane ICP for ``K`` poses at once.

    ``rotations`` ``[K, 3, 3]``, each started with ``translations`` ``[K, 3]`` (default: the
    centroids aligned; ``spacing``: the target's :func:`~equivreg.cloud.point_spacing`, when known); each step
    matches the moved source points (up to the prune's step ``PRUNE_AFTER``, every ⌈N / ``PRUNE_POINTS``⌉-th
    of them; then all) to their nearest target points, keeps the closest ``trim``
    fraction — from step ``CAP_AFTER`` on only those within ``MATCH_CAP`` target point spacings
    (partial overlap) — and solves the linearised point-to-plane least squares (about the target's centroid,
    so the result is equivariant to rotating and shifting either cloud). Returns the refined
    ``[K, 3, 3]`` rotations and ``[K, 3]`` translations, ``target ≈ source @ R.T + t``.

    >>> from equivreg.cloud import estimate_normals
    >>> d = np.random.default_rng(0).normal(size=(2000, 3)); P = d / np.linalg.norm(d, axis=1, keepdims=True) * [3, 2, 1]
    >>> R0 = Rotation.from_rotvec([[0.2, 0.0, 0.0], [0.0, 0.0, 3.0]]).as_matrix()  # 11° and 172° off the truth (I)
    >>> R, t = polish(P, P + 1.0, R0, target_normals=estimate_normals(P))
    >>> angle = np.degrees(np.linalg.norm(Rotation.from_matrix(R).as_rotvec(), axis=1))  # off the truth, after
    >>> bool(angle[0] < 1e-6 and np.allclose(t[0], 1.0)), bool(angle[1] > 170.0)  # local: the second stays flipped
    (True, True)
    """
    rotations, translations, _ = _polish(source, target, rotations, target_normals=target_normals, translations=translations,
                                         steps=steps, trim=trim, spacing=spacing)
    return rotations, translations


def _polish(source: np.ndarray, target: np.ndarray, rotations: np.ndarray, *, target_normals: np.ndarray,
            translations: np.ndarray | None, steps: int, trim: float = defaults.TRIM,
            spacing: float | None = None, capped: np.ndarray | None = None, prune: bool = True,
            first_step: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`polish`, and ``[K]`` whether each pose was refined to the end (``False``: pruned after
    ``PRUNE_AFTER`` steps, far worse than the best: it cannot win by fit, and need not be scored;
    ``prune=False``: none is).
    ``capped`` ``[K]``: poses whose matches beyond ``MATCH_CAP`` are dropped from the first step on
    (poses that start on the overlap, :class:`~equivreg.registration.Proposal`'s ``capped``).
    ``first_step``: the polish goes on from that step (poses already polished that many steps): steps
    ``first_step`` … ``first_step + steps − 1``, each as it would run in one polish of them all."""
    rotations = np.array(rotations, dtype=np.float64)  # [K, 3, 3], a copy: refined in place
    centre = target.mean(axis=0)
    tgt = target - centre  # [M, 3], centred: the linearisation's origin
    if translations is None:  # [K, 3], in centred coordinates
        shift = -np.einsum("kij,j->ki", rotations, source.mean(axis=0))
    else:
        shift = np.array(translations, dtype=np.float64).reshape(-1, 3) - centre
    tree = NearestNeighbours(tgt)
    cap = defaults.MATCH_CAP * (point_spacing(tgt) if spacing is None else spacing)
    coarse = strided(source, len(source), defaults.PRUNE_POINTS)  # the points matched up to the prune
    active = np.arange(len(rotations))  # the poses still refined
    capped = np.zeros(len(rotations), dtype=bool) if capped is None else np.asarray(capped, dtype=bool)
    for i in range(first_step, first_step + steps):
        rot, k = rotations[active], len(active)
        points = coarse if i <= defaults.PRUNE_AFTER else source
        n = len(points)
        keep = max(1, int(trim * n))
        moved = points @ rot.transpose(0, 2, 1) + shift[active, None]  # [k, N, 3] (matmul: BLAS, ~10x einsum's speed)
        dist, idx = tree.query(moved.reshape(-1, 3))
        dist, idx = dist.reshape(k, n), idx.reshape(k, n)
        near = dist <= np.partition(dist, keep - 1, axis=1)[:, keep - 1 : keep]  # [k, N] the trimmed matches
        capping = capped[active] | (i >= defaults.CAP_AFTER)  # close to a fit: matches beyond the cap are parts the other cloud lacks
        if capping.any():
            near &= (dist <= cap) | ~capping[:, None]
        if prune and i == defaults.PRUNE_AFTER and k > 1:  # poses already far worse than the best are left where they are
            count = near.sum(axis=1)  # a capped pose may have no match left: it fits worst
            fit = np.divide((dist * near).sum(axis=1), count, out=np.full(k, np.inf), where=count > 0)
            good = fit <= defaults.PRUNE_RATIO * fit.min()
            active, rot, moved, dist, idx, near, k = active[good], rot[good], moved[good], dist[good], idx[good], near[good], int(good.sum())
        normal = target_normals[idx]  # [k, N, 3]
        residual = ((tgt[idx] - moved) * normal).sum(axis=2) * near  # [k, N]
        jac = _plane_jacobian(moved, normal, near)  # [k, N, 6]
        hess = jac.transpose(0, 2, 1) @ jac  # [k, 6, 6]
        damp = 1e-9 * np.trace(hess, axis1=1, axis2=2)[:, None, None] * np.eye(6) + 1e-300 * np.eye(6)
        step = np.linalg.solve(hess + damp, jac.transpose(0, 2, 1) @ residual[..., None])[..., 0]  # [k, 6]
        turn = Rotation.from_rotvec(step[:, :3]).as_matrix()  # [k, 3, 3]
        rotations[active] = turn @ rot
        shift[active] = np.einsum("kij,kj->ki", turn, shift[active]) + step[:, 3:]
    refined = np.zeros(len(rotations), dtype=bool)
    refined[active] = True
    return rotations, shift + centre, refined


def _plane_jacobian(moved: np.ndarray, normal: np.ndarray, near: np.ndarray) -> np.ndarray:
    """Point-to-plane rows ``[p × n, n]`` ``[k, N, 6]`` (rotation ω, then translation δ) of the matched
    points (``near``; zero rows elsewhere). The cross product by components: ``np.cross`` moves axes
    in Python, a tenth of the polish's time on 1024-point pairs."""
    jac = np.empty(moved.shape[:2] + (6,))
    for row, (a, b) in enumerate(((1, 2), (2, 0), (0, 1))):
        np.multiply(moved[..., a], normal[..., b], out=jac[..., row])
        jac[..., row] -= moved[..., b] * normal[..., a]
    jac[..., 3:] = normal
    return np.multiply(jac, near[..., None], out=jac)


def icp(source: np.ndarray, target: np.ndarray, init: np.ndarray | None = None, *, method: str = "point-to-plane",
        threshold: float | None = None, max_iterations: int = defaults.ICP_MAX_ITERATIONS,
        max_points: int = defaults.ICP_POINTS) -> np.ndarray:
    """ICP (small_gicp) from ``init`` (4x4, default identity): the refined 4x4 transform,
    target ≈ T·source.

    ``init`` may be a stack ``[K, 4, 4]`` of starts: the clouds, the target's normals and k-d tree
    are prepared once and each start is refined (the result is ``[K, 4, 4]``). ``threshold`` (the
    correspondence distance) defaults to ``ICP_THRESHOLD`` d̄ of the target as ICP sees it
    (:func:`~equivreg.cloud.point_spacing`). Clouds over ``max_points`` use every
    ``⌈N / max_points⌉``-th point. small_gicp builds the tree and normals on every core (it holds the GIL) and
    aligns on one (repeatable to the bit). ``method``: ``"point-to-plane"`` or ``"point-to-point"``.

    >>> d = np.random.default_rng(0).normal(size=(3000, 3)); P = d / np.linalg.norm(d, axis=1, keepdims=True) * [3, 2, 1]
    >>> T0 = np.eye(4); T0[:3, :3], T0[:3, 3] = Rotation.from_rotvec([0.03, 0.0, 0.0]).as_matrix(), 0.97  # near the truth
    >>> T = icp(P, P + 1.0, T0)
    >>> bool(np.allclose(T[:3, :3], np.eye(3), atol=1e-4)), bool(np.allclose(T[:3, 3], 1.0, atol=1e-4))
    (True, True)
    """
    import small_gicp
    import torch

    kinds = {"point-to-plane": "PLANE_ICP", "point-to-point": "ICP"}
    if method not in kinds:
        raise ValueError(f"method must be one of {', '.join(kinds)}, got {method!r}")
    threads = torch.get_num_threads()
    src, tgt = (np.ascontiguousarray(strided(c, len(c), max_points), dtype=np.float64) for c in (source, target))
    spacing = icp_spacing(tgt, max_points)  # of the points ICP matches against
    thr = defaults.ICP_THRESHOLD * spacing if threshold is None else threshold
    tgt_cloud, src_cloud = small_gicp.PointCloud(tgt), small_gicp.PointCloud(src)
    tree = small_gicp.KdTree(tgt_cloud, num_threads=threads)
    if method == "point-to-plane":
        small_gicp.estimate_normals(tgt_cloud, tree, num_neighbors=defaults.ICP_NORMAL_NEIGHBOURS, num_threads=threads)
    starts = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    # the alignment on one thread: on more its sums are reduced in a varying order, and the same call
    # gave poses differing in the last bits (two threads gained nothing measurable in register's batches)
    out = [small_gicp.align(tgt_cloud, src_cloud, tree, init_T_target_source=T0, registration_type=kinds[method],
                            max_correspondence_distance=thr, num_threads=1, max_iterations=max_iterations,
                            translation_epsilon=defaults.ICP_TRANSLATION_EPS * spacing).T_target_source
           for T0 in starts.reshape(-1, 4, 4)]
    return np.stack(out).reshape(starts.shape)


def icp_spacing(target: np.ndarray, max_points: int = defaults.ICP_POINTS) -> float:
    """The point spacing d̄ of ``target`` ``[N, 3]`` as :func:`icp` sees it (every ``⌈N / max_points⌉``-th
    point): its default threshold is ``ICP_THRESHOLD`` of it."""
    return point_spacing(strided(target, len(target), max_points))


def refine_icp(source: np.ndarray, target: np.ndarray, transform: np.ndarray, threshold: float | None = None) -> np.ndarray:
    """Point-to-plane ICP started from a global estimate ``transform`` (4x4, or a stack ``[K, 4, 4]``);
    ``threshold``: as :func:`icp`'s."""
    return icp(source, target, transform, method="point-to-plane", threshold=threshold)
