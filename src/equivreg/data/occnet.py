"""The Occupancy Networks data format (used by the paper's code), read and written.

One folder per shape::

    <shape>/pointcloud.npz   points [S, 3], normals [S, 3], loc [3], scale []
    <shape>/points.npz       points [Q, 3] float16, occupancies packbits(bool [Q]), loc [3], scale []

Coordinates are normalised as OccNet does: ``x' = (x − loc) / scale`` with ``loc`` the bounding-box
centre and ``scale = max extent / (1 − padding)``; queries lie uniformly in the cube
``[−(1 + q)/2, (1 + q)/2]³`` (``q`` the query padding, OccNet's 0.1), optionally plus near-surface
samples.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError

__all__ = ["ShapeRecord", "occnet_normalization", "write_occnet_shape", "read_occnet_shape", "is_occnet_shape"]


@dataclass(frozen=True, eq=False)
class ShapeRecord:
    """One shape, in its normalised frame: a surface sample and (optionally) labelled queries."""

    name: str
    surface: np.ndarray  # [S, 3]
    normals: np.ndarray | None = None  # [S, 3]
    queries: np.ndarray | None = None  # [Q, 3]
    occupancy: np.ndarray | None = None  # [Q] bool
    loc: np.ndarray | None = None  # [3]: original = normalised * scale + loc
    scale: float = 1.0
    category: str | None = None
    split: str | None = None

    def __post_init__(self) -> None:
        if self.surface.ndim != 2 or self.surface.shape[1] != 3:
            raise InputError(f"{self.name}: surface must be [S, 3], got {list(self.surface.shape)}")
        if self.normals is not None and self.normals.shape != self.surface.shape:
            raise InputError(f"{self.name}: normals {list(self.normals.shape)} do not match surface {list(self.surface.shape)}")
        if (self.queries is None) != (self.occupancy is None):
            raise InputError(f"{self.name}: queries and occupancy come together")
        if self.queries is not None:
            if self.queries.ndim != 2 or self.queries.shape[1] != 3:
                raise InputError(f"{self.name}: queries must be [Q, 3], got {list(self.queries.shape)}")
            if self.occupancy.shape != (len(self.queries),) or self.occupancy.dtype != bool:
                raise InputError(f"{self.name}: occupancy must be bool [{len(self.queries)}], got {self.occupancy.dtype} {list(self.occupancy.shape)}")


def occnet_normalization(lo: np.ndarray, hi: np.ndarray, padding: float = 0.0) -> tuple[np.ndarray, float]:
    """``(loc, scale)`` for a bounding box ``[lo, hi]``: centre, and largest extent / (1 − padding)."""
    if not 0.0 <= padding < 1.0:
        raise InputError(f"padding must lie in [0, 1), got {padding}")
    extent = float(np.max(np.asarray(hi) - np.asarray(lo)))
    if not extent > 0:
        raise InputError("the shape has zero extent")
    return (np.asarray(lo, dtype=np.float64) + hi) / 2.0, extent / (1.0 - padding)


def is_occnet_shape(folder: str | os.PathLike[str]) -> bool:
    """True when ``folder`` holds a complete shape (both files)."""
    f = Path(folder)
    return (f / "pointcloud.npz").is_file() and (f / "points.npz").is_file()


def write_occnet_shape(folder: str | os.PathLike[str], record: ShapeRecord, meta: dict | None = None) -> None:
    """Write ``record`` (and ``meta`` as ``meta.json``) to ``folder`` atomically: a hidden temporary
    sibling folder is renamed into place, so a folder either is complete or does not exist."""
    if record.queries is None:
        raise InputError(f"{record.name}: no labelled queries to write")
    folder = Path(folder)
    folder.parent.mkdir(parents=True, exist_ok=True)
    loc = np.zeros(3) if record.loc is None else np.asarray(record.loc, dtype=np.float64)
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", dir=folder.parent))
    try:
        np.savez(
            tmp / "pointcloud.npz",
            points=record.surface.astype(np.float32),
            normals=(np.zeros_like(record.surface) if record.normals is None else record.normals).astype(np.float32),
            loc=loc.astype(np.float32),
            scale=np.float32(record.scale),
        )
        np.savez(
            tmp / "points.npz",
            points=record.queries.astype(np.float16),
            occupancies=np.packbits(record.occupancy.astype(bool)),
            loc=loc.astype(np.float32),
            scale=np.float32(record.scale),
        )
        if meta is not None:
            (tmp / "meta.json").write_text(json.dumps(meta))
        if folder.exists():
            shutil.rmtree(folder)
        os.replace(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def read_occnet_shape(folder: str | os.PathLike[str], *, category: str | None = None, split: str | None = None) -> ShapeRecord:
    """Read a shape folder; ``points.npz`` is optional (surface-only shapes)."""
    folder = Path(folder)
    pc_path = folder / "pointcloud.npz"
    if not pc_path.is_file():
        raise InputError(f"{folder}: no pointcloud.npz (not an OccNet shape folder)")
    try:
        with np.load(pc_path) as pc:
            surface = pc["points"].astype(np.float64)
            normals = pc["normals"].astype(np.float64) if "normals" in pc else None
            loc = pc["loc"].astype(np.float64) if "loc" in pc else np.zeros(3)
            scale = float(pc["scale"]) if "scale" in pc else 1.0
        queries = occupancy = None
        if (folder / "points.npz").is_file():
            with np.load(folder / "points.npz") as pts:
                queries = pts["points"].astype(np.float64)
                occupancy = np.unpackbits(pts["occupancies"])[: len(queries)].astype(bool)
    except (KeyError, ValueError, OSError, EOFError, zipfile.BadZipFile) as exc:
        raise InputError(f"{folder}: unreadable OccNet files ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    return ShapeRecord(folder.name, surface, normals, queries, occupancy, loc, scale, category, split)
