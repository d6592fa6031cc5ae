import numpy as np
import pytest
import torch

from equivreg.nn import (
    EdgeInit,
    VNEdgeConv,
    VNBatchNorm,
    VNInvariant,
    VNLeakyReLU,
    VNLinear,
    VNLinearLeakyReLU,
    VNMaxPool,
    VNMeanPool,
    VNResnetBlock,
    assert_equivariant,
    ball_indices,
    equivariance_error,
    kernel_centroids,
    knn_indices,
    neighbour_features,
)

F64 = torch.float64


def vn_input(b=2, c=6, n=17, seed=0):
    return torch.randn(b, c, 3, n, generator=torch.Generator().manual_seed(seed), dtype=F64)


LAYERS = {
    "linear": lambda: VNLinear(6, 5),
    "relu": lambda: VNLeakyReLU(6, negative_slope=0.0),
    "leaky_relu": lambda: VNLeakyReLU(6, negative_slope=0.2),
    "leaky_relu_shared": lambda: VNLeakyReLU(6, share_nonlinearity=True),
    "linear_leaky_relu": lambda: VNLinearLeakyReLU(6, 4),
    "batchnorm_train": lambda: VNBatchNorm(6).train(),
    "batchnorm_eval": lambda: VNBatchNorm(6).eval(),
    "resnet_block": lambda: VNResnetBlock(6, 4),
    "resnet_block_same_width": lambda: VNResnetBlock(6),
}


@pytest.mark.parametrize("name", sorted(LAYERS))
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_layer_equivariance(name, dtype):
    torch.manual_seed(1)
    assert_equivariant(LAYERS[name](), vn_input(), dtype=dtype)


@pytest.mark.parametrize("width", [4, 6], ids=["shortcut", "identity"])
def test_resnet_block_on_a_pooled_half_equals_the_block_on_the_concatenation(width):
    """``block(x, pooled=p)`` is ``block(cat([x, p expanded]))``: the pooled part's maps run once per cloud."""
    torch.manual_seed(2)
    block = VNResnetBlock(6, width).to(F64)
    x, pooled = vn_input(c=3), vn_input(c=3, n=1, seed=1)
    whole = torch.cat([x, pooled.expand(-1, -1, -1, x.shape[-1])], dim=1)
    assert torch.allclose(block(x, pooled=pooled), block(whole), atol=1e-12)


@pytest.mark.parametrize("pool", [VNMeanPool(), VNMaxPool(6)], ids=["mean", "max"])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_pooling_equivariance_and_permutation_invariance(pool, dtype):
    x = vn_input()
    assert_equivariant(pool, x, dtype=dtype)
    perm = torch.randperm(x.shape[-1])
    p = pool.to(F64)
    assert torch.allclose(p(x[..., perm]), p(x), atol=1e-12)
    assert p(x, keepdim=True).shape == (2, 6, 3, 1)


def test_max_pool_picks_an_input_vector():
    x = vn_input()
    out = VNMaxPool(6).to(F64)(x)  # [B, C, 3]
    dist = (x - out.unsqueeze(-1)).norm(dim=2).amin(dim=-1)
    assert float(dist.max()) == 0.0


@pytest.mark.parametrize("orthonormal", [True, False])
def test_invariant_layer(orthonormal):
    layer = VNInvariant(8, orthonormal=orthonormal)
    x = vn_input(c=8)
    assert_equivariant(layer, x, out_vector_dim=None)  # the invariant output
    assert_equivariant(lambda v: layer.to(F64)(v)[1], x)  # the frame rotates with the input
    if orthonormal:
        frame = layer.to(F64)(x)[1].movedim(-1, 1)  # [B, N, 3, 3]
        eye = torch.eye(3, dtype=F64).expand_as(frame)
        assert torch.allclose(frame @ frame.transpose(-1, -2), eye, atol=1e-3)  # up to eps / |v| of the normalisation


def test_vn_relu_removes_the_negative_half_space():
    layer = VNLeakyReLU(1, negative_slope=0.0).to(F64)
    with torch.no_grad():
        layer.direction.fill_(1.0)  # d = v itself: <v, d> >= 0, v passes unchanged
    v = torch.randn(1, 1, 3, 5, dtype=F64)
    assert torch.allclose(layer(v), v)
    with torch.no_grad():
        layer.direction.fill_(-1.0)  # d = -v: the whole v is projected away
    with torch.no_grad():
        assert float(layer(v).abs().max()) < 1e-5  # up to the eps in 1 / (|d|² + eps)


def test_leaky_relu_slope_one_is_identity():
    x = vn_input()
    assert torch.allclose(VNLeakyReLU(6, negative_slope=1.0).to(F64)(x), x)


def test_batchnorm_is_safe_on_zero_vectors():
    bn = VNBatchNorm(6).train().to(F64)
    x = vn_input()
    x[:, 2] = 0.0  # a channel of zero vectors
    x.requires_grad_(True)
    out = bn(x)
    out.pow(2).sum().backward()
    assert bool(torch.isfinite(out).all()) and float(out[:, 2].detach().abs().max()) == 0.0
    assert bool(torch.isfinite(x.grad).all())


def test_helper_detects_a_broken_layer():
    with pytest.raises(AssertionError, match="equivariance error"):
        assert_equivariant(torch.relu, vn_input())  # element-wise ReLU is not equivariant
    assert equivariance_error(lambda x: x.norm(dim=2), vn_input(), out_vector_dim=None) < 1e-12


def points(b=2, n=64, seed=0):
    p = torch.randn(b, n, 3, generator=torch.Generator().manual_seed(seed), dtype=F64)
    return p - p.mean(dim=1, keepdim=True)


def test_knn_excludes_self_and_is_nearest():
    p = points()
    idx = knn_indices(p, 5)
    assert idx.shape == (2, 64, 5)
    assert not bool((idx == torch.arange(64).view(1, 64, 1)).any())
    d = torch.cdist(p, p)
    d.diagonal(dim1=-2, dim2=-1).fill_(float("inf"))
    assert torch.equal(idx.sort(dim=-1).values, d.topk(5, dim=-1, largest=False).indices.sort(dim=-1).values)


def test_kdtree_search_matches_the_dense_one_with_duplicates():
    """The CPU path (k-d trees) and the dense path find the same neighbours, duplicates included."""
    from equivreg.nn._edge import _nearest, _nearest_kdtree

    p = points(n=100).double()
    p[:, 10:14] = p[:, 3:4]  # five copies of point 3: self must go, the other copies stay
    (d_kd, i_kd), (d_dense, i_dense) = _nearest_kdtree(p, 8), _nearest(p, 8)
    assert not bool((i_kd == torch.arange(100).view(1, 100, 1)).any())
    assert torch.allclose(d_kd, d_dense, atol=1e-12)
    assert set(i_kd[0, 3].tolist()) >= {10, 11, 12, 13}
    many = p.clone()
    many[:, 20:40] = p[:, 50:51]  # 21 coincident points, more than m + 1: still m neighbours, self excluded
    from scipy.spatial import cKDTree

    raw = cKDTree(many[0].numpy()).query(many[0].numpy(), k=9)[1]
    assert (raw != np.arange(100)[:, None]).all(axis=1).any()  # some rows lack self: the drop-the-last branch runs
    d, i = _nearest_kdtree(many, 8)
    assert i.shape == (2, 100, 8) and not bool((i == torch.arange(100).view(1, 100, 1)).any()) and float(d[:, 25].max()) == 0.0
    assert torch.allclose(d, _nearest(many, 8)[0], atol=1e-12)
    assert _nearest_kdtree(p[:, :1], 0)[1].shape == (2, 1, 0)  # one point: no neighbours


def test_ball_indices_stay_in_the_ball_when_it_is_full():
    p = points(n=200)
    idx = ball_indices(p, 4, radius=1.0, generator=torch.Generator().manual_seed(0))
    d = torch.cdist(p, p).gather(-1, idx)
    counts = (torch.cdist(p, p) < 1.0).sum(-1) - 1  # others in the ball
    full = counts >= 4
    assert bool((d[full] < 1.0).all())
    assert not bool((idx == torch.arange(200).view(1, 200, 1)).any())
    # sparse balls are topped up by the nearest outside points
    lonely = ball_indices(p, 4, radius=1e-6)
    assert torch.equal(lonely.sort(-1).values, knn_indices(p, 4).sort(-1).values)


def test_kernel_centroids_weight_the_ball_and_are_continuous(monkeypatch):
    p = points(n=60)
    m = kernel_centroids(p, 0.9)
    d2 = torch.cdist(p, p).square()
    w = (1 - d2 / 0.81).clamp_min(0) * (1 - torch.eye(60, dtype=F64))
    expected = (w @ p) / w.sum(-1, keepdim=True)
    lonely = w.sum(-1) == 0
    assert bool(lonely.any()) and bool((~lonely).any())  # both cases occur at this radius
    assert torch.allclose(m[~lonely], expected[~lonely], atol=1e-12)
    assert torch.equal(m[lonely], p[lonely])  # no neighbour: the point itself (a zero offset)
    perm = torch.randperm(60)
    assert torch.allclose(kernel_centroids(p[:, perm], 0.9), m[:, perm], atol=1e-12)  # order-free
    # a point crossing the ball's edge moves the centroids by little (kNN would swap a neighbour)
    q = p.clone()
    q[0, 0] += 1e-6
    assert float((kernel_centroids(q, 0.9) - m).abs().max()) < 1e-4
    import equivreg.nn._edge as edge  # row blocks give the same answer

    monkeypatch.setattr(edge, "_BLOCK", 2 * 60 * 7)
    assert torch.allclose(kernel_centroids(p, 0.9), m, atol=1e-12)


def test_edge_init_equals_the_unpooled_edge_convolution():
    torch.manual_seed(0)
    layer = EdgeInit(7, k=5).to(F64)
    p = points()
    idx = knn_indices(p, 5)  # [B, N, k]
    nbrs = torch.stack([p[b][idx[b]] for b in range(2)])  # [B, N, k, 3]
    xi = p.unsqueeze(2).expand_as(nbrs)
    edge = torch.stack([nbrs - xi, xi, torch.cross(nbrs, xi, dim=-1)], dim=1)  # [B, 3, N, k, 3]
    full = torch.einsum("oc,bcnkv->bovnk", layer.linear.weight, edge)  # [B, out, 3, N, k]: the released layout
    assert torch.allclose(layer(p), full.mean(dim=-1), atol=1e-12)


@pytest.mark.parametrize("radius,ball", [(None, "random"), (0.8, "random"), (0.8, "kernel")])
@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_edge_init_equivariance(radius, ball, dtype):
    layer = EdgeInit(8, k=6, radius=radius, ball=ball)
    assert_equivariant(layer, points(), in_vector_dim=-1, out_vector_dim=2, dtype=dtype)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_edge_conv_equals_the_layer_on_every_edge_and_is_equivariant(dtype):
    """``VNEdgeConv(C, O)(x, idx)`` is ``VNLinearLeakyReLU(2C, O)`` on each ``[x_j − x_i, x_i]``, averaged over ``j``."""
    torch.manual_seed(3)
    conv = VNEdgeConv(6, 4).to(F64)
    x, idx = vn_input(), torch.randint(0, 17, (2, 17, 5), generator=torch.Generator().manual_seed(4))
    at_j = neighbour_features(x, idx)  # [B, C, 3, N, k]
    edges = torch.cat([at_j - x[..., None], x[..., None].expand_as(at_j)], dim=1)  # [B, 2C, 3, N, k]
    plain = VNLinearLeakyReLU(12, 4).to(F64)
    plain.load_state_dict(conv.state_dict())
    assert torch.allclose(conv(x, idx), plain(edges).mean(dim=-1), atol=1e-12)
    assert_equivariant(lambda v: conv.to(v.dtype)(v, idx), vn_input(), dtype=dtype)
