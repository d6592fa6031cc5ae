"""Neighbourhoods and the edge-convolution layer that lifts raw points to VN features."""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from ._layers import VNLinear, VNLinearLeakyReLU, _channel_matmul, _vn_leaky_relu

__all__ = ["knn_indices", "ball_indices", "kernel_centroids", "BALLS", "EdgeInit", "neighbour_features", "VNEdgeConv"]

#: The ball neighbourhoods of :class:`EdgeInit` (with a radius): k random points in it, or every point kernel-weighted.
BALLS = ("random", "kernel")


#: Largest distance block materialised at once (elements): bounds memory for big clouds.
_BLOCK = 1 << 25


def _nearest(points: torch.Tensor, m: int, score=None) -> tuple[torch.Tensor, torch.Tensor]:
    """The ``m`` smallest of ``score(d2)`` per point, self excluded: ``(values, indices)`` ``[B, N, m]``.

    Squared distances are computed in row blocks of at most :data:`_BLOCK` elements.
    """
    b, n, _ = points.shape
    rows = max(1, _BLOCK // max(1, b * n))
    vals, idxs = [], []
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        d2 = torch.cdist(points[:, start:stop], points).square()  # [B, rows, N]
        if score is not None:
            d2 = score(d2)
        d2[:, torch.arange(stop - start), torch.arange(start, stop)] = float("inf")
        v, i = d2.topk(m, dim=-1, largest=False)
        vals.append(v)
        idxs.append(i)
    return torch.cat(vals, dim=1), torch.cat(idxs, dim=1)


def _nearest_kdtree(points: torch.Tensor, m: int) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`_nearest` without a score, by k-d trees (:class:`~equivreg.cloud.NearestNeighbours`; CPU):
    ``O(N log N)`` instead of the ``N × N`` distance matrix, and distances in float64. Self is dropped by
    index, so duplicate points (which may come first) stay neighbours as with the dense search."""
    from ..cloud import NearestNeighbours

    b, n, _ = points.shape
    if m < 1:  # a single point: no neighbours
        return points.new_zeros(b, n, 0), torch.zeros(b, n, 0, dtype=torch.long)
    vals, idxs = [], []
    for cloud in points.detach().to(torch.float64).numpy():
        d, i = NearestNeighbours(cloud).query(cloud, k=m + 1)  # [N, m + 1] ascending
        keep = i != np.arange(n)[:, None]
        keep[~(~keep).any(axis=1), m] = False  # self not among them (≥ m + 1 duplicates): drop the last
        vals.append(d[keep].reshape(n, m) ** 2)
        idxs.append(i[keep].reshape(n, m))
    d2 = torch.from_numpy(np.stack(vals)).to(points.dtype)
    return d2, torch.from_numpy(np.stack(idxs))


#: Extra nearest candidates examined for ties at the k-th neighbour (a square grid ties 8 at once).
_TIE_CANDIDATES = 16


def knn_indices(points: torch.Tensor, k: int) -> torch.Tensor:
    """Indices ``[B, N, k]`` of each point's ``k`` nearest neighbours, the point itself excluded.

    Distances equal to within rounding (``1e-9`` of the cloud's mean squared radius in float64,
    ``1e-5`` in float32) count as ties and are broken by the candidates' distance to the centroid,
    not by their index: quantised real data (e.g. ModelNet's 6-decimal coordinates) is full of
    exact ties, and index order would make the neighbourhoods depend on point order and rotation.

    >>> p = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [3, 0, 0]]])
    >>> knn_indices(p, 1).squeeze(-1).tolist()
    [[1, 0, 1]]
    """
    with torch.no_grad():
        m = min(k + _TIE_CANDIDATES, points.shape[1] - 1)
        search = _nearest_kdtree if points.device.type == "cpu" else _nearest
        d2c, idx = search(points, m)  # [B, N, K'] ascending
        centred = points - points.mean(dim=1, keepdim=True)
        r2 = (centred * centred).sum(dim=-1)  # [B, N] rotation- and order-invariant tie key
        tol = 1e-9 if points.dtype == torch.float64 else 1e-5
        quantum = tol * r2.mean(dim=1).clamp_min(torch.finfo(points.dtype).tiny)  # [B]
        bins = torch.floor(d2c / quantum.view(-1, 1, 1))
        nearest = idx[..., :k].clone()
        # Points whose k + 1 nearest have no tie keep the search's order (the sort below would too):
        # noisy real clouds have almost none; only the others are sorted.
        tied = (bins[..., 1 : k + 1] == bins[..., :k]).any(dim=-1) if m > k else torch.ones(bins.shape[:2], dtype=torch.bool, device=bins.device)
        if tied.any():
            cloud, point = tied.nonzero(as_tuple=True)
            candidates, bins = idx[cloud, point], bins[cloud, point]  # [T, K']
            key = r2[cloud[:, None], candidates]
            order = key.argsort(dim=-1, stable=True)  # secondary key first...
            order = order.gather(-1, bins.gather(-1, order).argsort(dim=-1, stable=True))  # ...then stable by distance
            nearest[cloud, point] = candidates.gather(-1, order[..., :k])
        return nearest


def ball_indices(points: torch.Tensor, k: int, radius: float, generator: torch.Generator | None = None) -> torch.Tensor:
    """``k`` neighbours drawn at random among the points within ``radius`` (self excluded), ``[B, N, k]``.

    Where a ball holds fewer than ``k`` other points, the nearest points outside it fill the rest (the
    supplement's ball sampling). For a fixed random state the choice is rotation invariant, but the
    draws follow point order: permuted copies get other neighbours (the supplement's 3.35° on copies).
    """
    r2 = radius * radius

    def score(d2: torch.Tensor) -> torch.Tensor:
        # In-ball points get a random score in [0, r²), others keep d² (≥ r²): the k smallest scores
        # are k random in-ball points, topped up by the nearest outside.
        noise = torch.rand(d2.shape, generator=generator, dtype=d2.dtype, device=d2.device)
        return torch.where(d2 < r2, noise * r2, d2)

    with torch.no_grad():
        return _nearest(points, k, score)[1]


def kernel_centroids(points: torch.Tensor, radius: float) -> torch.Tensor:
    """Each point's neighbour centroid ``[B, N, 3]`` over every other point within ``radius``, weighted
    by ``1 − d²/radius²`` (the point itself where none is that near).

    Unlike k nearest or k random in-ball neighbours, the weights are continuous in the points: no
    neighbour enters or leaves at once under noise, resampling or rounding, and the result depends
    neither on point order nor on a random state. Distances are taken in row blocks of at most
    :data:`_BLOCK` elements.

    >>> p = torch.tensor([[[0.0, 0, 0], [0.1, 0, 0], [5, 0, 0]]])
    >>> kernel_centroids(p, 0.5).shape
    torch.Size([1, 3, 3])
    """
    b, n, _ = points.shape
    rows = max(1, _BLOCK // max(1, b * n))
    sq = points.square().sum(dim=-1)  # [B, N]
    out = []
    for start in range(0, n, rows):
        stop = min(n, start + rows)
        block = points[:, start:stop]
        w = torch.baddbmm(sq[:, start:stop, None] + sq[:, None, :], block, points.transpose(1, 2), alpha=-2)  # d² [B, rows, N]
        # 1 − d²/r², clamped: in place where no gradient is taken (2x faster at inference)
        w = (1 - w / radius**2).clamp_min(0) if w.requires_grad else w.mul_(-1 / radius**2).add_(1).clamp_min_(0)
        w[:, torch.arange(stop - start), torch.arange(start, stop)] = 0
        total = w.sum(dim=-1, keepdim=True)
        centroid = torch.bmm(w, points) / total.clamp_min(torch.finfo(points.dtype).tiny)
        out.append(torch.where(total > 0, centroid, block))
    return torch.cat(out, dim=1)


class EdgeInit(nn.Module):
    """The encoder's first layer: edge features ``[x_j − x_i, x_i, x_j × x_i]`` over ``k`` neighbours,
    a ``VNLinear(3, out)`` and a mean over the neighbours: ``[B, N, 3] -> [B, out, 3, N]``.

    The layer is linear in the edge features, so the mean over ``j`` is taken first:
    ``mean_j [x_j − x_i, x_i, x_j × x_i] = [m_i − x_i, x_i, m_i × x_i]`` with ``m_i`` the neighbours'
    centroid. That is the same result as the released code's ``[B, out, 3, N, k]`` tensor, pooled, at
    ``1/k`` of the memory and matmul work.

    Args:
        out_channels: VN channels produced.
        k: neighbours per point (kNN and random ball).
        radius: ``None`` for kNN; otherwise the ball's radius.
        ball: with ``radius``: ``"random"``, ``k`` random neighbours in the ball (the supplement's);
            ``"kernel"``, every point in the ball weighted by ``1 − d²/radius²``
            (:func:`kernel_centroids`; ``k`` unused).
    """

    def __init__(self, out_channels: int, k: int = 20, radius: float | None = None, ball: str = "random") -> None:
        super().__init__()
        if k < 1:
            raise ValueError(f"k must be >= 1, got {k}")
        if ball not in BALLS:
            raise ValueError(f"ball must be one of {BALLS}, got {ball!r}")
        self.k, self.radius, self.ball = k, radius, ball
        self.linear = VNLinear(3, out_channels)

    def centroids(self, points: torch.Tensor) -> torch.Tensor:
        """``[B, N, 3] -> [B, N, 3]``: each point's neighbour centroid ``m_i``."""
        if self.radius is not None and self.ball == "kernel":
            return kernel_centroids(points, self.radius)
        b, n, _ = points.shape
        idx = self.neighbours(points)  # [B, N, k]
        nbrs = points.gather(1, idx.reshape(b, n * self.k, 1).expand(b, n * self.k, 3))  # [B, N·k, 3]
        return nbrs.reshape(b, n, self.k, 3).mean(dim=2)

    def neighbours(self, points: torch.Tensor) -> torch.Tensor:
        """``[B, N, 3] -> [B, N, k]`` neighbour indices (kNN or ball)."""
        if self.radius is None:
            return knn_indices(points, self.k)
        return ball_indices(points, self.k, self.radius)

    def forward(self, points: torch.Tensor) -> torch.Tensor:
        m = self.centroids(points)  # [B, N, 3]
        feat = torch.stack([m - points, points, torch.cross(m, points, dim=-1)], dim=1)  # [B, 3, N, 3]
        return self.linear(feat.transpose(2, 3))  # [B, out, 3, N]

    def extra_repr(self) -> str:
        return f"k={self.k}, radius={self.radius}" + (f", ball={self.ball!r}" if self.radius is not None else "")


def neighbour_features(x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:
    """Each point's neighbours' features: ``x [B, C, 3, N]``, ``idx [B, N, k]`` -> ``[B, C, 3, N, k]``."""
    b, c, _, n = x.shape
    flat = idx.reshape(b, 1, 1, -1).expand(b, c, 3, -1)
    return x.gather(3, flat).reshape(b, c, 3, n, idx.shape[-1])


class VNEdgeConv(VNLinearLeakyReLU):
    """A VN linear leaky ReLU on each edge's ``[x_j − x_i, x_i]`` (``2 · in_channels``), averaged over the
    neighbours ``j`` of each point: ``x [B, C, 3, N]``, ``idx [B, N, k]`` -> ``[B, out, 3, N]``.

    Both of its maps are linear in the edge, so they act on the points first and the edges only add:
    ``k``× fewer multiply-adds than forming the ``[B, 2C, 3, N, k]`` edges (the same result; tested).

    >>> conv = VNEdgeConv(4, 6)
    >>> conv(torch.randn(2, 4, 3, 10), torch.randint(0, 10, (2, 10, 5))).shape
    torch.Size([2, 6, 3, 10])
    """

    def __init__(self, in_channels: int, out_channels: int, negative_slope: float = 0.2) -> None:
        super().__init__(2 * in_channels, out_channels, negative_slope)

    def forward(self, x: torch.Tensor, idx: torch.Tensor) -> torch.Tensor:  # type: ignore[override]
        c = x.shape[1]

        def on_edges(weight: torch.Tensor) -> torch.Tensor:  # weight · [x_j − x_i, x_i] for every edge
            at_j = _channel_matmul(weight[:, :c], x)
            return neighbour_features(at_j, idx) + (_channel_matmul(weight[:, c:], x) - at_j)[..., None]

        return _vn_leaky_relu(on_edges(self.linear.weight), on_edges(self.direction), self.negative_slope).mean(dim=-1)
