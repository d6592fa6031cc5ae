"""Shapes, sampling and (later) datasets and perturbations."""

from .sampling import farthest_point_sample, random_sample
from .shapes import SHAPE_FAMILIES, procedural_mesh, procedural_points

__all__ = ["farthest_point_sample", "random_sample", "SHAPE_FAMILIES", "procedural_mesh", "procedural_points"]
