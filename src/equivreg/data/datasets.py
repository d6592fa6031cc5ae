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

import json
import os
from collections import OrderedDict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from ..errors import InputError
from .occnet import ShapeRecord, occnet_normalization, read_occnet_shape
from .prepare import PrepareConfig, label_shape
from .sources import RawShape, discover

__all__ = ["ShapeDataset", "OccNetDataset", "ModelNetResampledDataset", "SourceDataset", "ConcatShapes", "ShapeSubset", "open_dataset"]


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
        found = {p.parent for p in self.root.glob("*/pointcloud.npz")} | {p.parent for p in self.root.glob("*/*/pointcloud.npz")}
        folders = sorted(f for f in found if not f.name.startswith("."))  # hidden: unfinished writes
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
            try:
                meta = json.loads((f / "meta.json").read_text()) if (f / "meta.json").is_file() else {}
            except json.JSONDecodeError:
                raise InputError(f"{f / 'meta.json'}: not valid JSON") from None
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
        try:
            data = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
        except (ValueError, OSError) as exc:
            raise InputError(f"{path}: unreadable ({str(exc).splitlines()[0]})") from None
        if data.shape[1] < 6:
            raise InputError(f"{path}: expected rows x,y,z,nx,ny,nz")
        pts = data[:, :3]
        loc, scale = occnet_normalization(pts.min(axis=0), pts.max(axis=0))
        return ShapeRecord(self.names[i], (pts - loc) / scale, data[:, 3:6], loc=loc, scale=scale, category=self.categories[i], split=self.split)


class SourceDataset(ShapeDataset):
    """Any source of :func:`~equivreg.data.sources.discover`, sampled and labelled on access; the
    last ``cache`` shapes are kept. ``split`` keeps the shapes of that split (ModelNet layouts)."""

    def __init__(self, source: str | os.PathLike[str], cfg: PrepareConfig | None = None, *, split: str | None = None,
                 cache: int = 256) -> None:
        self.cfg = cfg or PrepareConfig()
        self.shapes: list[RawShape] = [s for s in discover(source, seed=self.cfg.seed) if split is None or s.split == split]
        if not self.shapes:
            raise InputError(f"{source}: no shapes in split {split!r}")
        self.names = [s.name for s in self.shapes]
        self.categories = [s.category for s in self.shapes]
        self.cache_size = cache
        self._cache: OrderedDict[int, ShapeRecord] = OrderedDict()  # picklable, unlike lru_cache

    def __getitem__(self, i: int) -> ShapeRecord:
        if i in self._cache:
            self._cache.move_to_end(i)
            return self._cache[i]
        record = label_shape(self.shapes[i], self.cfg)[0]
        self._cache[i] = record
        if len(self._cache) > self.cache_size:
            self._cache.popitem(last=False)
        return record


class ConcatShapes(ShapeDataset):
    """Several shape datasets as one."""

    def __init__(self, parts: list[ShapeDataset]) -> None:
        self.parts = parts
        self.index = [(p, i) for p in parts for i in range(len(p))]
        self.names = [p.names[i] for p, i in self.index]
        self.categories = [p.categories[i] for p, i in self.index]

    def __getitem__(self, i: int):
        part, j = self.index[i]
        return part[j]


class ShapeSubset(ShapeDataset):
    """Items ``indices`` of a shape dataset."""

    def __init__(self, base: ShapeDataset, indices: list[int]) -> None:
        self.base, self.indices = base, list(indices)
        self.names = [base.names[i] for i in self.indices]
        self.categories = [base.categories[i] for i in self.indices]

    def __getitem__(self, i: int):
        return self.base[self.indices[i]]


def open_dataset(path: str | os.PathLike[str], split: str | None = None, **kwargs) -> ShapeDataset:
    """The dataset for ``path``: prepared OccNet folders, a ``modelnet40_normal_resampled`` tree,
    or any other source (labelled on access). ``kwargs`` go to that dataset's constructor."""
    p = Path(os.fspath(path))
    if p.is_dir() and (any(p.glob("*/pointcloud.npz")) or any(p.glob("*/*/pointcloud.npz"))):
        return OccNetDataset(p, split, **kwargs)
    if p.is_dir() and (p / "modelnet40_shape_names.txt").is_file():
        if kwargs:
            raise InputError(f"{p}: a modelnet40_normal_resampled tree takes no options, got {sorted(kwargs)}")
        return ModelNetResampledDataset(p, split)
    return SourceDataset(path, split=split, **kwargs)
