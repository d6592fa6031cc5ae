"""Reading and writing point clouds and meshes.

Point files: PLY (vertex-only), PCD, XYZ/TXT/CSV/PTS (first three columns), NPY/NPZ (``[N, ≥3]``).
Meshes: OFF, OBJ, STL, GLB/GLTF and PLY with faces, sampled uniformly on their surface.
trimesh reads PLY and meshes (one call tells a mesh from a cloud), Open3D reads PCD and writes
PLY; both are imported lazily so that ``import equivreg`` stays fast.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .errors import InputError

__all__ = ["POINT_SUFFIXES", "MESH_SUFFIXES", "check_readable", "read_points", "write_ply", "is_mesh_file"]

POINT_SUFFIXES = (".ply", ".pcd", ".xyz", ".txt", ".csv", ".pts", ".npy", ".npz")
MESH_SUFFIXES = (".off", ".obj", ".stl", ".glb", ".gltf", ".ply")
_TEXT_SUFFIXES = (".xyz", ".txt", ".csv", ".pts")
DEFAULT_MESH_SAMPLES = 10_000


def is_mesh_file(path: str | os.PathLike[str]) -> bool:
    """True for suffixes that can only hold meshes (PLY may hold either)."""
    return Path(path).suffix.lower() in MESH_SUFFIXES and Path(path).suffix.lower() != ".ply"


def _as_xyz(arr: np.ndarray, path: Path) -> np.ndarray:
    arr = np.asarray(arr)
    if arr.ndim != 2 or arr.shape[1] < 3:
        raise InputError(f"{path}: expected an array of shape [N, 3] (or more columns), got {list(arr.shape)}")
    if not np.issubdtype(arr.dtype, np.number):
        raise InputError(f"{path}: array of type {arr.dtype} is not numeric")
    return np.ascontiguousarray(arr[:, :3], dtype=np.float64)


def _read_text(path: Path) -> np.ndarray:
    with open(path, encoding="utf-8", errors="strict") as f:
        lines = [ln.strip() for ln in f if ln.strip() and not ln.lstrip().startswith("#")]
    if not lines:
        raise InputError(f"{path}: the file holds no points")
    delimiter = "," if "," in lines[0] else None
    try:
        float(lines[0].split(delimiter)[0])
    except ValueError:
        lines = lines[1:]  # a header such as "x,y,z"
    rows = []
    for i, ln in enumerate(lines):
        parts = ln.split(delimiter)
        if len(parts) < 3:
            raise InputError(f"{path}: line {i + 1} has {len(parts)} column(s); need x y z")
        try:
            rows.append([float(v) for v in parts[:3]])
        except ValueError:
            raise InputError(f"{path}: line {i + 1} is not numeric: {ln[:60]!r}") from None
    if not rows:
        raise InputError(f"{path}: the file holds no points")
    return np.asarray(rows, dtype=np.float64)


def _read_npz(path: Path) -> np.ndarray:
    with np.load(path, allow_pickle=False) as z:
        keys = list(z.keys())
        for key in ("points", "xyz", "pointcloud", "pc"):
            if key in keys:
                return _as_xyz(z[key], path)
        if len(keys) == 1:
            return _as_xyz(z[keys[0]], path)
    raise InputError(f"{path}: no 'points' array among {keys}")


def _sample_mesh(mesh, path: Path, n: int, seed: int) -> np.ndarray:
    import trimesh

    if len(mesh.faces) == 0 or float(mesh.area) <= 0.0:
        raise InputError(f"{path}: the mesh has no surface (no faces or zero area)")
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=seed)
    return np.asarray(pts, dtype=np.float64)


def _read_trimesh(path: Path, mesh_samples: int, seed: int) -> np.ndarray:
    import trimesh

    loaded = trimesh.load(path, process=False)
    if isinstance(loaded, trimesh.Scene):
        if not loaded.geometry:
            raise InputError(f"{path}: the file holds no geometry")
        loaded = loaded.to_mesh() if hasattr(loaded, "to_mesh") else loaded.dump(concatenate=True)
    if isinstance(loaded, trimesh.Trimesh) and len(loaded.faces) > 0:
        return _sample_mesh(loaded, path, mesh_samples, seed)
    if is_mesh_file(path):
        raise InputError(f"{path}: the mesh has no faces")
    vertices = getattr(loaded, "vertices", None)
    if vertices is None:
        raise InputError(f"{path}: no points or mesh found")
    return _as_xyz(np.asarray(vertices), path)


def _read_pcd(path: Path) -> np.ndarray:
    import open3d as o3d

    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.io.read_point_cloud(str(path), format="pcd")
    return np.asarray(cloud.points, dtype=np.float64).reshape(-1, 3)


def check_readable(path: Path) -> None:
    """Raise :class:`~equivreg.errors.InputError` unless ``path`` is an existing, readable regular file."""
    if not path.exists():
        raise InputError(f"{path}: no such file")
    if not path.is_file():
        raise InputError(f"{path}: not a regular file")
    if not os.access(path, os.R_OK):
        raise InputError(f"{path}: permission denied")


def read_points(path: str | os.PathLike[str], *, mesh_samples: int = DEFAULT_MESH_SAMPLES, seed: int = 0) -> np.ndarray:
    """Read a point file, or sample ``mesh_samples`` points on a mesh's surface: ``[N, 3]`` float64.

    Raises :class:`~equivreg.errors.InputError` (naming the file) for a missing, empty, unreadable
    or malformed file, and for files without points.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    check_readable(path)
    if path.stat().st_size == 0:
        raise InputError(f"{path}: the file is empty")
    if suffix not in POINT_SUFFIXES + MESH_SUFFIXES:
        supported = " ".join(sorted(set(POINT_SUFFIXES + MESH_SUFFIXES)))
        raise InputError(f"{path}: unsupported file type {suffix or '(none)'}; supported: {supported}")
    try:
        if suffix in _TEXT_SUFFIXES:
            pts = _read_text(path)
        elif suffix == ".npy":
            pts = _as_xyz(np.load(path, allow_pickle=False), path)
        elif suffix == ".npz":
            pts = _read_npz(path)
        elif suffix == ".pcd":
            pts = _read_pcd(path)
        else:
            pts = _read_trimesh(path, mesh_samples, seed)
    except InputError:
        raise
    except Exception as exc:  # any parser failure: one line naming the file
        reason = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"{path}: cannot read {suffix[1:].upper()} file ({reason})") from None
    if pts.shape[0] == 0:
        raise InputError(f"{path}: the file holds no points")
    return pts


def write_ply(path: str | os.PathLike[str], points: np.ndarray) -> None:
    """Write ``points [N, 3]`` as a binary PLY point cloud in double precision (via Open3D).

    Double precision matters: a float32 copy of a cloud differs from it by rounding, which is
    enough to change which points farthest-point subsampling picks.
    """
    import open3d as o3d

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise InputError(f"{path}: points to write must be [N, 3], got {list(pts.shape)}")
    path = Path(path)
    if not path.parent.exists():
        raise InputError(f"{path}: folder {path.parent} does not exist")
    o3d.utility.set_verbosity_level(o3d.utility.VerbosityLevel.Error)
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    if not o3d.io.write_point_cloud(str(path), cloud, write_ascii=False):
        raise InputError(f"{path}: cannot write the file")
