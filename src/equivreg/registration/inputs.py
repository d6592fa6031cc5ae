"""What a user may pass as a cloud, turned into validated ``[N, 3]`` float64 points (and normals, when given)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from typing import Any, NamedTuple, Union

import numpy as np
import torch
from tqdm import tqdm

from ..errors import InputError
from ..geometry import check_cloud_rank
from ..io import read_points, sample_mesh
from . import defaults

__all__ = ["CloudLike", "Cloud", "as_cloud", "as_points", "describe", "read_inputs"]

#: Anything ``register`` accepts as a cloud: a path; an ``[N, 3]`` array or tensor (``[N, 6]``: with
#: normals, which verification then uses); an Open3D ``PointCloud`` (legacy or tensor; its normals
#: used when it has them) or ``TriangleMesh``; a trimesh ``Trimesh``, ``Scene`` or ``PointCloud``.
#: Meshes are sampled on their surface exactly as mesh files are (``DEFAULT_MESH_SAMPLES`` points, seeded).
CloudLike = Union[str, "os.PathLike[str]", np.ndarray, torch.Tensor, Any]


class Cloud(NamedTuple):
    """A validated cloud: ``points [N, 3]`` and, when the input had them, unit ``normals [N, 3]``."""

    points: np.ndarray
    normals: np.ndarray | None = None


def describe(cloud: CloudLike, default: str) -> str:
    """The label of a cloud in messages: its path, or ``default``."""
    return os.fspath(cloud) if isinstance(cloud, (str, os.PathLike)) else default


def _from_library(cloud: Any, name: str, seed: int) -> np.ndarray | tuple[np.ndarray, np.ndarray] | None:
    """Points of an Open3D or trimesh object (meshes sampled on their surface as mesh files are; an
    Open3D cloud's normals too, when it has them); ``None`` for anything else."""
    module = type(cloud).__module__
    if isinstance(cloud, np.ndarray):  # trimesh's TrackedArray and other array subclasses are arrays
        return None
    if module.startswith("trimesh"):
        import trimesh

        if isinstance(cloud, trimesh.Scene):
            if not cloud.geometry:
                raise InputError(f"{name}: the scene holds no geometry")
            cloud = cloud.to_mesh() if hasattr(cloud, "to_mesh") else cloud.dump(concatenate=True)
        faces, vertices = getattr(cloud, "faces", None), getattr(cloud, "vertices", None)
        if vertices is None:
            raise InputError(f"{name}: a {type(cloud).__name__} holds no points")
        return sample_mesh(vertices, faces, name, seed=seed) if faces is not None and len(faces) else np.asarray(vertices, dtype=np.float64)
    if module.startswith("open3d"):
        if hasattr(cloud, "to_legacy"):  # open3d.t.geometry: PointCloud, TriangleMesh
            cloud = cloud.to_legacy()
        if hasattr(cloud, "triangles") and len(cloud.triangles):
            return sample_mesh(np.asarray(cloud.vertices), np.asarray(cloud.triangles), name, seed=seed)
        if hasattr(cloud, "points"):
            pts = np.asarray(cloud.points, dtype=np.float64)
            return (pts, np.asarray(cloud.normals, dtype=np.float64)) if cloud.has_normals() else pts
    return None


def _array_of(cloud: CloudLike, name: str, seed: int) -> np.ndarray | tuple[np.ndarray, np.ndarray]:
    """The raw array behind any :data:`CloudLike` (``[N, C]``), or points and normals."""
    if isinstance(cloud, (str, os.PathLike)):
        return read_points(cloud, seed=seed)
    if isinstance(cloud, torch.Tensor):
        if cloud.is_complex():
            raise InputError(f"{name}: complex points are not coordinates")
        return cloud.detach().to("cpu", torch.float64).numpy()
    found = _from_library(cloud, name, seed)
    if found is not None:
        return found
    arr = cloud if isinstance(cloud, np.ndarray) else None
    if arr is not None and not (np.issubdtype(arr.dtype, np.integer) or np.issubdtype(arr.dtype, np.floating)):
        raise InputError(f"{name}: an array of {arr.dtype} is not coordinates (need integers or floats)")
    try:
        return np.asarray(cloud, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{name}: cannot use a {type(cloud).__name__} as a point cloud") from None


def _split_columns(arr: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray | None]:
    """``[N, 3]`` points, or ``[N, 6]`` points and normals."""
    if arr.ndim == 2 and arr.shape[0] in (3, 6) and arr.shape[1] not in (3, 6):
        raise InputError(f"{name}: expected points as rows [N, 3], got {list(arr.shape)} (transposed? pass cloud.T)")
    if arr.ndim != 2 or arr.shape[1] not in (3, 6):
        raise InputError(f"{name}: expected points of shape [N, 3] (or [N, 6] with normals), got {list(arr.shape)}")
    return (arr, None) if arr.shape[1] == 3 else (arr[:, :3], arr[:, 3:])


def as_cloud(cloud: CloudLike, name: str, *, min_points: int = 1, seed: int = 0) -> Cloud:
    """Validate and convert any :data:`CloudLike` to a :class:`Cloud` (C-contiguous float64).

    Raises :class:`~equivreg.errors.InputError` naming ``name`` for a wrong shape, NaN/Inf, fewer than
    ``min_points`` points, coordinates beyond ``MAX_COORDINATE``, or collinear/coincident points.
    Normals (``[N, 6]`` arrays, Open3D clouds that have them, sampled meshes) are normalised to unit
    length; zero or non-finite ones make the cloud's normals be estimated instead (``normals=None``).
    """
    raw = _array_of(cloud, name, seed)
    if isinstance(raw, tuple):
        pts, normals = raw
    else:
        pts, normals = _split_columns(np.asarray(raw, dtype=np.float64), name)
    pts = np.ascontiguousarray(pts, dtype=np.float64)  # views with any strides
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{name}: expected points of shape [N, 3], got {list(pts.shape)}")
    bad = ~np.isfinite(pts).all(axis=1)
    if bad.any():
        raise InputError(f"{name}: {int(bad.sum())} of {len(pts)} points contain NaN or Inf")
    if len(pts) < min_points:
        raise InputError(f"{name}: {len(pts)} points; the encoder needs at least {min_points} (its neighbours k + 1)")
    if float(np.abs(pts).max()) > defaults.MAX_COORDINATE:
        raise InputError(f"{name}: coordinates up to {float(np.abs(pts).max()):.3g}: beyond {defaults.MAX_COORDINATE:g}, "
                         "where squared distances overflow; rescale the cloud")
    check_cloud_rank(torch.from_numpy(pts), name=name)
    return Cloud(pts, _unit_normals(normals))


def _unit_normals(normals: np.ndarray | None) -> np.ndarray | None:
    if normals is None or len(normals) == 0:
        return None
    length = np.linalg.norm(normals, axis=1, keepdims=True)
    if not (np.isfinite(length).all() and (length > 0).all()):
        return None
    return np.ascontiguousarray(normals / length, dtype=np.float64)


def as_points(cloud: CloudLike, name: str, *, min_points: int = 1, seed: int = 0) -> np.ndarray:
    """:func:`as_cloud`'s points alone: ``[N, 3]`` float64.

    >>> as_points(np.eye(3)[[0, 1, 2, 0]] * [1.0, 2.0, 3.0], "demo").shape
    (4, 3)
    """
    return as_cloud(cloud, name, min_points=min_points, seed=seed).points


def _check_pairs(pairs: object, names: Sequence[tuple[str, str]] | None) -> None:
    if isinstance(pairs, (str, os.PathLike, np.ndarray, torch.Tensor)) or not isinstance(pairs, Sequence):
        raise InputError(f"pairs must be a list of (source, target) tuples, got a {type(pairs).__name__}")
    for i, pair in enumerate(pairs):
        if isinstance(pair, (str, bytes)) or not isinstance(pair, Sequence) or len(pair) != 2:
            raise InputError(f"pairs[{i}] must be a (source, target) tuple, got {type(pair).__name__}")
    if names is not None and (len(names) != len(pairs) or any(len(n) != 2 for n in names)):
        raise InputError(f"names must hold one (source, target) label per pair: {len(pairs)} pairs, {len(names)} names")


def read_inputs(pairs: Sequence[tuple[CloudLike, CloudLike]], names: Sequence[tuple[str, str]] | None, *, min_points: int,
                seed: int, progress: bool = False) -> tuple[list[Cloud], list[tuple[int, int]], list[tuple[str, str]]]:
    """Each distinct input (same path or same object) read and validated once: the clouds, each
    pair's two indices into them, and each pair's labels."""
    _check_pairs(pairs, names)
    read: dict[object, int] = {}
    inputs: list[Cloud] = []
    pair_inputs: list[tuple[int, int]] = []
    labels: list[tuple[str, str]] = []
    for i, (src, tgt) in enumerate(tqdm(pairs, desc="preparing", unit="pair", disable=None if progress else True)):
        ends, pair_labels = [], []
        for cloud, role in ((src, "source"), (tgt, "target")):
            name = names[i][role == "target"] if names is not None else describe(cloud, f"{role} #{i}" if len(pairs) > 1 else role)
            key = os.fspath(cloud) if isinstance(cloud, (str, os.PathLike)) else id(cloud)
            if key not in read:
                read[key] = len(inputs)
                inputs.append(as_cloud(cloud, name, min_points=min_points, seed=seed))
            ends.append(read[key])
            pair_labels.append(name)
        pair_inputs.append((ends[0], ends[1]))
        labels.append((pair_labels[0], pair_labels[1]))
    return inputs, pair_inputs, labels
