"""The Occupancy Networks data format (used by the paper's code), read and written.

One folder per shape::

    <shape>/pointcloud.npz   points [S, 3], normals [S, 3], loc [3], scale []
    <shape>/points.npz       points [Q, 3] float16, occupancies packbits(bool [Q]), loc [3], scale []
    <shape>/.equivreg-shape  marker: equivreg wrote this folder (and may replace it)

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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .._files import TMP_SUFFIX
from ..errors import InputError

__all__ = [
    "SHAPE_MARKER",
    "ShapeRecord",
    "occnet_normalization",
    "write_occnet_shape",
    "read_occnet_shape",
    "is_occnet_shape",
    "written_by_equivreg",
    "remove_interrupted_writes",
]

#: File in every folder :func:`write_occnet_shape` makes, written first: the proof that equivreg
#: wrote the folder, so that only such folders are ever replaced or cleaned up.
SHAPE_MARKER = ".equivreg-shape"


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


def written_by_equivreg(folder: str | os.PathLike[str]) -> bool:
    """True when ``folder`` carries :data:`SHAPE_MARKER`: :func:`write_occnet_shape` made it."""
    return (Path(folder) / SHAPE_MARKER).is_file()


def _temporary_sibling(folder: Path) -> Path:
    """A new hidden folder ``.<name>.<random>.equivreg-tmp`` beside ``folder``, marked as equivreg's."""
    tmp = Path(tempfile.mkdtemp(prefix=f".{folder.name}.", suffix=TMP_SUFFIX, dir=folder.parent))
    (tmp / SHAPE_MARKER).write_text("written by equivreg\n")  # first: even a killed write is provably ours
    return tmp


def write_occnet_shape(
    folder: str | os.PathLike[str],
    record: ShapeRecord,
    meta: dict | None = None,
    *,
    replaceable: Callable[[Path], bool] = written_by_equivreg,
) -> None:
    """Write ``record`` (and ``meta`` as ``meta.json``) to ``folder`` atomically: a hidden temporary
    sibling folder is renamed into place, so a folder either is complete or does not exist.

    An existing ``folder`` is replaced only when ``replaceable(folder)`` proves it equivreg's own
    (by default: it carries :data:`SHAPE_MARKER`); anything else there raises :class:`InputError`
    and is left untouched.
    """
    if record.queries is None:
        raise InputError(f"{record.name}: no labelled queries to write")
    folder = Path(folder)
    if os.path.lexists(folder) and not replaceable(folder):
        raise InputError(f"{folder} exists and was not written by equivreg; move it or write elsewhere")
    folder.parent.mkdir(parents=True, exist_ok=True)
    loc = np.zeros(3) if record.loc is None else np.asarray(record.loc, dtype=np.float64)
    tmp = _temporary_sibling(folder)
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
        _rename_into_place(tmp, folder)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def _rename_into_place(tmp: Path, folder: Path) -> None:
    """Rename ``tmp`` onto ``folder``. An old ``folder`` (already proven replaceable) is first moved
    into a marked temporary folder and removed last, so no moment loses both versions."""
    if not os.path.lexists(folder):
        os.replace(tmp, folder)  # fails, touching nothing, if a non-empty folder appeared meanwhile
        return
    old = _temporary_sibling(folder)
    os.replace(folder, old / folder.name)
    try:
        os.replace(tmp, folder)
    except BaseException:
        try:
            os.replace(old / folder.name, folder)  # keep the old version
        except OSError:  # something took its place meanwhile: keep the old version where it is, and say so
            raise OSError(f"{folder} could not be replaced; its previous version is kept in {old}") from None
        shutil.rmtree(old)
        raise
    shutil.rmtree(old)  # only once the new version is in place


def remove_interrupted_writes(parent: str | os.PathLike[str]) -> None:
    """Remove from ``parent`` the temporary folders that killed :func:`write_occnet_shape` calls left:
    those named ``.*.equivreg-tmp`` that carry :data:`SHAPE_MARKER` or are empty. Nothing else."""
    for tmp in Path(parent).glob(f".*{TMP_SUFFIX}"):
        if tmp.is_dir() and not tmp.is_symlink() and (written_by_equivreg(tmp) or not any(tmp.iterdir())):
            shutil.rmtree(tmp)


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
