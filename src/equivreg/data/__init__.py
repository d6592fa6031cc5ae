"""Data: procedural shapes, shape sources and datasets, the OccNet format, ``prepare``, real scans,
the virtual scanner, perturbations and training loaders."""

from .._lazy import lazy_attributes

# Loaded on first use (PEP 562): a prepare worker or a reader of one module does not import torch
# through the loaders.
_LAZY = {
    **dict.fromkeys(['ModelNetResampledDataset', 'OccNetDataset', 'ShapeDataset', 'SourceDataset', 'open_dataset'], ".datasets"),
    **dict.fromkeys(['OccupancySamples', 'PairSamples', 'RandomCounts', 'make_loader'], ".loaders"),
    **dict.fromkeys(['ShapeRecord', 'read_occnet_shape', 'write_occnet_shape'], ".occnet"),
    **dict.fromkeys(['CONDITIONS', 'RegistrationPair', 'adjacent_frames_pair', 'aligned_pair', 'compose', 'make_pair', 'noise', 'outliers', 'plane_crop', 'subsample', 'virtual_view_pair'], ".perturb"),
    **dict.fromkeys(['PrepareConfig', 'PrepareReport', 'prepare'], ".prepare"),
    **dict.fromkeys(['farthest_point_sample', 'normalize_cloud', 'random_sample'], "..cloud"),
    **dict.fromkeys(['VirtualScanner', 'view_pair', 'viewpoints'], ".scanner"),
    **dict.fromkeys(['FragmentPair', 'FramePair', 'SevenScenesSequence', 'ThreeDMatchScene'], ".scans"),
    **dict.fromkeys(['SHAPE_FAMILIES', 'ProceduralShape', 'procedural_mesh', 'procedural_points', 'procedural_shape'], ".shapes"),
    **dict.fromkeys(['RawShape', 'discover'], ".sources"),
}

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

__getattr__, __dir__ = lazy_attributes(__name__, globals(), _LAZY)
