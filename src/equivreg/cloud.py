"""One cloud on its own: normalisation, subsampling, point spacing, normals and principal frames.

Everything here is a pure function of one ``[N, 3]`` float64 cloud (points are rows). The encoder's
input (:func:`normalize_cloud`, :func:`farthest_point_sample`) and the geometry every registration
stage measures with (:func:`point_spacing`, :func:`estimate_normals`, :func:`principal_frames`) live
here so that training, inference and evaluation share one definition.
"""

from __future__ import annotations

import numpy as np

__all__ = ["CANONICAL_RMS_RADIUS", "NORMAL_RADIUS", "NORMAL_NEIGHBOURS", "normalize_cloud", "farthest_point_indices", "farthest_point_sample",
           "random_indices", "random_sample", "NearestNeighbours", "point_spacing", "open3d_cloud", "orient_outward", "estimate_normals", "principal_frames", "relative_gap", "variance_gaps"]

#: Clouds enter the encoder centred and scaled to this RMS distance from their centroid, in training
#: and at inference alike.
CANONICAL_RMS_RADIUS = 0.5


def normalize_cloud(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Centre a cloud ``[N, 3]`` on its centroid and scale it to RMS radius 0.5: ``(normalised, centroid, scale)``.

    >>> p, c, s = normalize_cloud(np.array([[0.0, 0, 0], [2, 0, 0]]))
    >>> bool(np.allclose(p, [[-0.5, 0, 0], [0.5, 0, 0]])), bool(np.allclose(c, [1, 0, 0])), bool(np.isclose(s, 2.0))
    (True, True, True)
    """
    centroid = points.mean(axis=0)
    centred = points - centroid
    scale = float(np.sqrt((centred**2).sum(axis=1).mean())) / CANONICAL_RMS_RADIUS
    return centred / scale, centroid, scale


def _argmax_lexicographic(keys: list[np.ndarray], rtol: float, among: np.ndarray | None = None) -> int:
    """Index maximising ``keys[0]``, ties (within ``rtol``) broken by ``keys[1]``, then ``keys[2]``...;
    among the indices ``among`` only (ascending), where given; the first of any tie left."""
    idx = np.arange(len(keys[0])) if among is None else among
    for key in keys:
        k = key[idx]
        top = k.max()
        idx = idx[k >= top - rtol * abs(top)]
        if len(idx) == 1:
            break
    return int(idx[0])


def farthest_point_indices(points: np.ndarray, n: int, *, rtol: float = 1e-9) -> np.ndarray:
    """Indices ``[n]`` of ``n`` of the ``[N, 3]`` points by farthest-point sampling (all of them if ``N <= n``).

    The selection is independent of the cloud's orientation and point order, so rotated, permuted
    copies subsample to rotated copies of one subset. Plain FPS (e.g. Open3D's) breaks ties by point
    index, and quantised real data (ModelNet's 6-decimal files) is full of exact ties: here a choice
    within ``rtol`` of the best is a tie, broken by rotation-invariant keys (the Mahalanobis then the
    Euclidean distance to the centroid). Only exact symmetries of the cloud remain ambiguous.

    >>> P = np.random.default_rng(0).normal(size=(500, 3))
    >>> R = np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    >>> a, b = farthest_point_sample(P, 64), farthest_point_sample(P[::-1] @ R.T, 64)
    >>> bool(np.allclose(np.sort(a @ R.T, axis=0), np.sort(b, axis=0)))
    True
    """
    if len(points) <= n:
        return np.arange(len(points))
    centred = points - points.mean(axis=0)
    r2 = (centred**2).sum(axis=1)  # [N]
    maha = ((centred @ np.linalg.pinv(centred.T @ centred / len(points))) * centred).sum(axis=1)  # [N]
    first = _argmax_lexicographic([r2, maha], rtol)
    chosen = np.empty(n, dtype=np.int64)
    chosen[0] = first
    d2 = ((centred - centred[first]) ** 2).sum(axis=1)  # squared distance to the chosen set
    minus2, d2_new, tied = -2.0 * centred, np.empty_like(d2), np.empty(len(d2), dtype=bool)  # buffers: no temporaries
    for i in range(1, n):
        nxt = int(d2.argmax())
        top = d2[nxt]
        if np.count_nonzero(np.greater_equal(d2, top - rtol * top, out=tied)) > 1:  # a tie: decide by the invariant keys
            nxt = _argmax_lexicographic([maha, r2], rtol, np.flatnonzero(tied))
        chosen[i] = nxt
        # |x - c|² = |x|² - 2 x·c + |c|²: one mat-vec instead of an [N, 3] temporary
        np.dot(minus2, centred[nxt], out=d2_new)
        d2_new += r2
        d2_new += r2[nxt]
        np.minimum(d2, d2_new, out=d2)
    return chosen


def farthest_point_sample(points: np.ndarray, n: int, *, rtol: float = 1e-9) -> np.ndarray:
    """``n`` of the ``[N, 3]`` points by farthest-point sampling, ``[n, 3]`` (unchanged if ``N <= n``):
    :func:`farthest_point_indices`."""
    return points if len(points) <= n else points[farthest_point_indices(points, n, rtol=rtol)]


def random_indices(count: int, n: int, rng: np.random.Generator) -> np.ndarray:
    """Indices of ``n`` of ``count`` points drawn without replacement (all of them if ``count <= n``)."""
    return np.arange(count) if count <= n else rng.choice(count, size=n, replace=False)


def random_sample(points: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """``n`` points drawn without replacement (the paper's protocol for 7-Scenes); unchanged if ``N <= n``."""
    return points if len(points) <= n else points[random_indices(len(points), n, rng)]


#: Normals are fitted to the neighbours within this many point spacings (at most
#: :data:`NORMAL_NEIGHBOURS` of them): Open3D's usual hybrid search, scaled to the cloud.
NORMAL_RADIUS = 4.0
NORMAL_NEIGHBOURS = 30


class NearestNeighbours:
    """Nearest neighbours in a fixed cloud ``[M, 3]``: ``query(points [N, 3], k) -> (distances, indices)``,
    as scipy's ``cKDTree.query``, by small_gicp's k-d tree on every core (nearest: 2.4× cKDTree on one
    thread here, 2.5× on two; the encoder's 37 nearest of 1024 points: ~1.3× / 1.9×). The queries are
    most of the polish and the scoring. It holds the GIL, and runs on every core itself.

    >>> nn = NearestNeighbours(np.array([[0.0, 0, 0], [1, 0, 0]]))
    >>> d, i = nn.query(np.array([[0.9, 0, 0], [-1.0, 0, 0]]))
    >>> i.tolist(), bool(np.allclose(d, [0.1, 1.0]))
    ([1, 0], True)
    """

    def __init__(self, points: np.ndarray) -> None:
        import small_gicp
        import torch

        if len(points) == 0:  # small_gicp crashes the interpreter on an empty tree
            raise ValueError("NearestNeighbours needs at least one point")
        self._size = len(points)
        self._threads = torch.get_num_threads()
        self._tree = small_gicp.KdTree(np.ascontiguousarray(points, dtype=np.float64), num_threads=self._threads)

    def query(self, points: np.ndarray, k: int = 1) -> tuple[np.ndarray, np.ndarray]:
        """Distances and indices of each point's nearest (``[N]``), or ``k`` nearest in ascending order (``[N, k]``)."""
        if not 1 <= k <= self._size:  # small_gicp pads with index 2**64 - 1 instead of failing
            raise ValueError(f"k = {k}: must lie in [1, {self._size}] (the points in the tree)")
        # batch_knn_search for k = 1 too: the same neighbours as batch_nearest_neighbor_search, as arrays
        # instead of Python lists (1.6x on 25k queries, most of it the lists' conversion)
        idx, d2 = self._tree.batch_knn_search(np.ascontiguousarray(points, dtype=np.float64), k, num_threads=self._threads)
        if k == 1:
            idx, d2 = idx[:, 0], d2[:, 0]
        return np.sqrt(d2), idx.astype(np.intp)


def point_spacing(points: np.ndarray, sample: int = 2048, seed: int = 0) -> float:
    """Median distance from a point to its nearest other position ``d̄`` (on up to ``sample`` points):
    the scale that ICP thresholds and feature radii are set from, so they fit clouds of any size."""
    rng = np.random.default_rng(seed)
    sub = points if len(points) <= sample else points[rng.choice(len(points), sample, replace=False)]
    tree = NearestNeighbours(points)
    d = tree.query(sub, k=min(2, len(points)))[0].reshape(len(sub), -1)[:, -1]
    if (d == 0).any():  # duplicated points would make it 0 (and every normal a constant axis): look past them
        near = tree.query(sub, k=min(8, len(points)))[0].reshape(len(sub), -1)
        d = np.where(near > 0, near, np.inf).min(axis=1)
        d = d[np.isfinite(d)]
    return float(np.median(d)) if len(d) else 0.0


def open3d_cloud(points: np.ndarray, spacing: float | None = None, *, normals: bool = False):  # noqa: ANN201
    """An Open3D ``PointCloud`` of ``[N, 3]``; with ``normals``, those of :func:`estimate_normals`
    (``spacing``: :func:`point_spacing`, computed when not given)."""
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.ascontiguousarray(points, dtype=np.float64)))
    if normals:
        pc.normals = o3d.utility.Vector3dVector(estimate_normals(points, spacing))
    return pc


def orient_outward(points: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """``normals [N, 3]`` flipped to point away from the centroid of ``points [N, 3]`` (``n·(x − c) ≥ 0``).

    Open3D signs an estimated normal by the coordinate axes, so a turned copy of a cloud gets other
    signs, and sign-dependent descriptors (FPFH) differ between the two; a sign fixed by the cloud
    itself turns with it. Measured (2026-12-17, FPFH matches within ``RANSAC_INLIER`` spacings of the
    truth, 4096 points of 20 whole 3DMatch pairs): 1.4 % of matches right before, 2.3 % after.

    >>> p = np.array([[1.0, 0, 0], [-1, 0, 0]])
    >>> bool((orient_outward(p, np.array([[-1.0, 0, 0], [-1, 0, 0]])) == [[1, 0, 0], [-1, 0, 0]]).all())
    True
    """
    inward = ((points - points.mean(axis=0)) * normals).sum(axis=1) < 0
    return np.where(inward[:, None], -normals, normals)


def estimate_normals(points: np.ndarray, spacing: float | None = None) -> np.ndarray:
    """Unit normals ``[N, 3]`` (Open3D, within :data:`NORMAL_RADIUS` d̄, up to :data:`NORMAL_NEIGHBOURS`
    neighbours; oriented away from the centroid: :func:`orient_outward`) — the ones point-to-plane ICP and FPFH use.
    ``spacing``: the cloud's :func:`point_spacing` where it is known.

    Open3D's tensor API: the legacy ``PointCloud.estimate_normals`` gives the same normals (to 3e-6°
    on 40 crops) at 2.5× the time (3.4 against 1.4 ms for 1024 points).
    """
    import open3d as o3d

    pts = np.ascontiguousarray(points, dtype=np.float64)
    radius = NORMAL_RADIUS * (point_spacing(pts) if spacing is None else spacing)
    pc = o3d.t.geometry.PointCloud(o3d.core.Tensor(pts))
    pc.estimate_normals(max_nn=NORMAL_NEIGHBOURS, radius=radius)
    return orient_outward(pts, pc.point.normals.numpy())


def principal_frames(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Variances ``[3]`` (descending) and principal axes ``[3, 3]`` (columns, ``det = +1``) of ``[N, 3]``.

    >>> vals, axes = principal_frames(np.array([[2.0, 0, 0], [-2, 0, 0], [0, 1, 0], [0, -1, 0]]))
    >>> bool(np.allclose(vals, [2.0, 0.5, 0.0])), bool(np.allclose(np.abs(axes), np.eye(3)))
    (True, True)
    """
    c = points - points.mean(axis=0)
    vals, vecs = np.linalg.eigh(c.T @ c / len(c))
    vals, axes = vals[::-1].copy(), vecs[:, ::-1].copy()
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    return vals, axes


def relative_gap(vals: np.ndarray) -> float:
    """The smaller relative gap between successive variances ``(λ1−λ2)/λ1``, ``(λ2−λ3)/λ2``."""
    return float(min(variance_gaps(vals)))


def variance_gaps(vals: np.ndarray) -> tuple[float, float]:
    """The relative gaps ``(λ1−λ2)/λ1`` and ``(λ2−λ3)/λ2`` of descending variances ``[3]``."""
    return (vals[0] - vals[1]) / max(vals[0], 1e-300), (vals[1] - vals[2]) / max(vals[1], 1e-300)
