"""Vector Neuron layers, the edge-convolution input layer and equivariance test helpers.

Feature layout: ``[B, C, 3, ...]`` (batch, channels, vector axis, points...).
"""

from ._edge import BALLS, EdgeInit, VNEdgeConv, ball_indices, kernel_centroids, knn_indices, neighbour_features
from ._layers import (
    VNBatchNorm,
    VNInvariant,
    VNLeakyReLU,
    VNLinear,
    VNLinearLeakyReLU,
    VNMaxPool,
    VNMeanPool,
    VNResnetBlock,
)
from ._testing import EQUIVARIANCE_TOLERANCE, assert_equivariant, equivariance_error, rotate_vectors

__all__ = [
    "VNLinear",
    "VNLeakyReLU",
    "VNLinearLeakyReLU",
    "VNBatchNorm",
    "VNMaxPool",
    "VNMeanPool",
    "VNInvariant",
    "VNResnetBlock",
    "EdgeInit",
    "VNEdgeConv",
    "neighbour_features",
    "BALLS",
    "knn_indices",
    "ball_indices",
    "kernel_centroids",
    "EQUIVARIANCE_TOLERANCE",
    "assert_equivariant",
    "equivariance_error",
    "rotate_vectors",
]
