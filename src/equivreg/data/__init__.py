"""Data: procedural shapes, shape sources and datasets, the OccNet format, ``prepare``, real scans,
the virtual scanner, perturbations and training loaders."""

from .datasets import ModelNetResampledDataset, OccNetDataset, ShapeDataset, SourceDataset, open_dataset
from .loaders import OccupancySamples, PairSamples, RandomCounts, make_loader
from .occnet import ShapeRecord, read_occnet_shape, write_occnet_shape
from .perturb import (
    CONDITIONS,
    RegistrationPair,
    adjacent_frames_pair,
    aligned_pair,
    compose,
    make_pair,
    noise,
    outliers,
    plane_crop,
    subsample,
    virtual_view_pair,
)
from .prepare import PrepareConfig, PrepareReport, prepare
from ..cloud import farthest_point_sample, normalize_cloud, random_sample
from .scanner import VirtualScanner, view_pair, viewpoints
from .scans import FragmentPair, FramePair, SevenScenesSequence, ThreeDMatchScene
from .shapes import SHAPE_FAMILIES, ProceduralShape, procedural_mesh, procedural_points, procedural_shape
from .sources import RawShape, discover

__all__ = [
    "CONDITIONS",
    "FragmentPair",
    "FramePair",
    "ModelNetResampledDataset",
    "OccNetDataset",
    "OccupancySamples",
    "PairSamples",
    "PrepareConfig",
    "PrepareReport",
    "ProceduralShape",
    "RandomCounts",
    "RawShape",
    "RegistrationPair",
    "SHAPE_FAMILIES",
    "SevenScenesSequence",
    "ShapeDataset",
    "ShapeRecord",
    "SourceDataset",
    "ThreeDMatchScene",
    "VirtualScanner",
    "adjacent_frames_pair",
    "aligned_pair",
    "compose",
    "discover",
    "farthest_point_sample",
    "make_loader",
    "make_pair",
    "noise",
    "normalize_cloud",
    "open_dataset",
    "outliers",
    "plane_crop",
    "prepare",
    "procedural_mesh",
    "procedural_points",
    "procedural_shape",
    "random_sample",
    "read_occnet_shape",
    "subsample",
    "view_pair",
    "viewpoints",
    "virtual_view_pair",
    "write_occnet_shape",
]
