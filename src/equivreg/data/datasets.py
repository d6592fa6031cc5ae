"""One dataset interface over every shape source: a sequence of :class:`~equivreg.data.occnet.ShapeRecord`
(surface points + normals, and — where the source has volumes — query points + occupancy).

* :class:`OccNetDataset` — prepared folders (``equivreg prepare`` output, or the OccNet release layout);
* :class:`ModelNetResampledDataset` — the ``modelnet40_normal_resampled`` layout (surface + normals only);
* :class:`SourceDataset` — any :func:`~equivreg.data.sources.discover` source, labelled on access
  (procedural shapes exactly; meshes and voxel grids through the watertight pipeline — slow: prefer
  ``prepare`` once and :class:`OccNetDataset` for training).

:func:`open_dataset` picks the right one for a path.
"""

from __future__ import annotations

import functools
import json
import os
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError
from .occnet import ShapeRecord, read_occnet_shape
from .prepare import PrepareConfig, label_shape
from .sources import RawShape, discover

__all__ = ["ShapeDataset", "OccNetDataset", "ModelNetResampledDataset", "SourceDataset", "open_dataset"]


class ShapeDataset(Sequence):
    """A sequence of shapes; ``names[i]``, ``categories[i]`` describe item ``i`` without loading it."""

    names: list[str]
    categories: list[str | None]

    def __len__(self) -> int:
        return len(self.names)

    def __getitem__(self, i: int) -> ShapeRecord:  # pragma: no cover - abstract
        raise NotImplementedError

    def __repr__(self) -> str:
        return f"{type(self).__name__}({len(self)} shapes)"


class OccNetDataset(ShapeDataset):
    """Shape folders under ``root`` (``root/<shape>/`` or OccNet's ``root/<category>/<shape>/``).

    ``split`` keeps the shapes listed in ``<split>.lst`` files; category and split also come from
    each folder's ``meta.json`` (written by ``equivreg prepare``). ``require_occupancy`` drops
    surface-only shapes.
    """

    def __init__(self, root: str | os.PathLike[str], split: str | None = None, *, require_occupancy: bool = True) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise InputError(f"{self.root}: no such folder")
        folders = sorted({p.parent for p in self.root.glob("*/pointcloud.npz")} | {p.parent for p in self.root.glob("*/*/pointcloud.npz")})
        if require_occupancy:
            folders = [f for f in folders if (f / "points.npz").is_file()]
        keep = None
        if split is not None:
            lists = list(self.root.glob(f"{split}.lst")) + list(self.root.glob(f"*/{split}.lst"))
            if not lists:
                raise InputError(f"{self.root}: no {split}.lst split list")
            keep = {(lst.parent, n.strip()) for lst in lists for n in lst.read_text().split() if n.strip()}
        self.folders: list[Path] = []
        self.categories, self.splits = [], []
        for f in folders:
            meta = json.loads((f / "meta.json").read_text()) if (f / "meta.json").is_file() else {}
            if keep is not None and (f.parent, f.name) not in keep:
                continue
            self.folders.append(f)
            self.categories.append(meta.get("category") or (f.parent.name if f.parent != self.root else None))
            self.splits.append(meta.get("split", split))
        self.names = [f.name for f in self.folders]
        if not self.folders:
            raise InputError(f"{self.root}: no shape folders found" + (f" in split {split!r}" if split else ""))

    def __getitem__(self, i: int) -> ShapeRecord:
        return read_occnet_shape(self.folders[i], category=self.categories[i], split=self.splits[i])


class ModelNetResampledDataset(ShapeDataset):
    """``modelnet40_normal_resampled``: ``<class>/<class>_NNNN.txt`` rows ``x,y,z,nx,ny,nz``.

    ``split`` ("train" / "test") reads ``modelnet40_<split>.txt``; ``None`` takes every listed file.
    Shapes are normalised OccNet-style (bounding-box centre, largest extent 1). Surface only.
    """

    def __init__(self, root: str | os.PathLike[str], split: str | None = "test") -> None:
        self.root = Path(root)
        lists = [f"modelnet40_{split}.txt"] if split else ["modelnet40_train.txt", "modelnet40_test.txt"]
        names: list[str] = []
        for lst in lists:
            if (self.root / lst).is_file():
                names += [n.strip() for n in (self.root / lst).read_text().split() if n.strip()]
        if not names and split is None:
            names = sorted(p.stem for p in self.root.glob("*/*.txt"))
        self.names = [n for n in names if (self.root / n.rsplit("_", 1)[0] / f"{n}.txt").is_file()]
        if not self.names:
            raise InputError(f"{self.root}: no modelnet40_normal_resampled shapes" + (f" in split {split!r}" if split else ""))
        self.categories = [n.rsplit("_", 1)[0] for n in self.names]
        self.split = split

    def __getitem__(self, i: int) -> ShapeRecord:
        path = self.root / self.categories[i] / f"{self.names[i]}.txt"
        data = np.loadtxt(path, delimiter=",", dtype=np.float64)
        if data.ndim != 2 or data.shape[1] < 6:
            raise InputError(f"{path}: expected rows x,y,z,nx,ny,nz")
        pts = data[:, :3]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        loc, scale = (lo + hi) / 2.0, float((hi - lo).max())
        return ShapeRecord(self.names[i], (pts - loc) / scale, data[:, 3:6], loc=loc, scale=scale, category=self.categories[i], split=self.split)


class SourceDataset(ShapeDataset):
    """Any source of :func:`~equivreg.data.sources.discover`, sampled and labelled on access (cached)."""

    def __init__(self, source: str | os.PathLike[str], cfg: PrepareConfig | None = None, *, cache: int = 256) -> None:
        self.cfg = cfg or PrepareConfig()
        self.shapes: list[RawShape] = discover(source, seed=self.cfg.seed)
        self.names = [s.name for s in self.shapes]
        self.categories = [s.category for s in self.shapes]
        self._load = functools.lru_cache(maxsize=cache)(self._label)

    def _label(self, i: int) -> ShapeRecord:
        return label_shape(self.shapes[i], self.cfg)[0]

    def __getitem__(self, i: int) -> ShapeRecord:
        return self._load(i)


def open_dataset(path: str | os.PathLike[str], split: str | None = None, **kwargs) -> ShapeDataset:
    """The dataset for ``path``: prepared OccNet folders, a ``modelnet40_normal_resampled`` tree,
    or any other source (labelled on access)."""
    p = Path(os.fspath(path))
    if p.is_dir() and (any(p.glob("*/pointcloud.npz")) or any(p.glob("*/*/pointcloud.npz"))):
        return OccNetDataset(p, split, **kwargs)
    if p.is_dir() and (p / "modelnet40_shape_names.txt").is_file():
        return ModelNetResampledDataset(p, split)
    return SourceDataset(path, **kwargs)
