"""Where shapes come from: discovering raw shapes in what users have, and loading each as a mesh.

Supported sources (:func:`discover`):

* ``procedural[:N]`` — ``N`` (default 64) of the embedded procedural shapes (asymmetric families);
* a ModelNet-style ``.npz`` of voxel grids (``X_train``/``X_test``/``y_*``, e.g. ModelNet10 at 32³):
  each grid becomes the marching-cubes surface of the padded grid;
* a Sweet Home 3D furniture library: a ``.sh3f`` file or a folder of them (zip archives of OBJ
  models with a ``PluginFurnitureCatalog.properties`` giving each model's category);
* a folder of meshes (OFF/OBJ/PLY/STL/GLB), searched recursively; the ModelNet release layout
  ``<class>/{train,test}/<name>.off`` gives category and split, otherwise the parent folder names
  the category;
* a single mesh file.

A :class:`RawShape` is a small picklable description; :meth:`RawShape.load_mesh` does the work, so
shapes can be loaded in worker processes.
"""

from __future__ import annotations

import functools
import os
import re
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..io import MESH_SUFFIXES
from .shapes import SHAPE_FAMILIES, procedural_shape

__all__ = ["RawShape", "discover", "MODELNET10_CLASSES"]

#: Label order of the ModelNet10 voxel npz (alphabetical).
MODELNET10_CLASSES = ("bathtub", "bed", "chair", "desk", "dresser", "monitor", "night_stand", "sofa", "table", "toilet")
_MESH_EXT = tuple(s for s in MESH_SUFFIXES if s != ".gltf")


@dataclass(frozen=True)
class RawShape:
    """One shape of a source, not loaded yet."""

    name: str
    kind: str  # "mesh" | "sh3d" | "voxel" | "procedural"
    source: str  # file (mesh, archive, npz) or "procedural"
    key: str | int | tuple | None = None  # archive member, grid index, (family, seed)
    category: str | None = None
    split: str | None = None

    def load_mesh(self):
        """The shape's surface as a ``trimesh.Trimesh`` (raw coordinates, maybe not watertight)."""
        import trimesh

        if self.kind == "procedural":
            family, seed = self.key
            return procedural_shape(family, seed).mesh.copy()
        if self.kind == "voxel":
            return _voxel_mesh(self.source, self.key)
        if self.kind == "sh3d":
            with tempfile.TemporaryDirectory() as tmp:
                member = _extract_model(self.source, str(self.key), tmp)
                return _load_mesh_file(member, trimesh)
        return _load_mesh_file(Path(self.source), trimesh)


def _load_mesh_file(path: Path, trimesh):
    try:
        loaded = trimesh.load(path, force="mesh", process=False)
    except Exception as exc:
        raise InputError(f"{path}: cannot read mesh ({str(exc).splitlines()[0] if str(exc) else type(exc).__name__})") from None
    if not isinstance(loaded, trimesh.Trimesh) or len(loaded.faces) == 0:
        raise InputError(f"{path}: no triangles")
    return loaded


# --- voxel grids ----------------------------------------------------------------------------------


@functools.lru_cache(maxsize=4)
def _voxel_split(path: str, split: str) -> tuple[np.ndarray, tuple[int, ...]]:
    """One split's grids, bit-packed (ModelNet10 train: 16 MB instead of 640 MB of int32)."""
    with np.load(path) as z:
        grids = z[f"X_{split}"]
    return np.packbits(grids.reshape(len(grids), -1) > 0.5, axis=1), grids.shape[1:]


def _voxel_mesh(path: str, key: tuple[str, int]):
    import trimesh
    from skimage.measure import marching_cubes

    split, index = key
    packed, shape = _voxel_split(path, split)
    grid = np.unpackbits(packed[index])[: int(np.prod(shape))].reshape(shape).astype(bool)  # [D, H, W]
    if not grid.any():
        raise InputError(f"{path}: grid {split}[{index}] is empty")
    padded = np.pad(grid, 1).astype(np.float32)
    verts, faces, _, _ = marching_cubes(padded, level=0.5)
    # marching_cubes orients faces towards increasing values (inside): flip to outward normals
    return trimesh.Trimesh(verts - 1.0, faces[:, ::-1], process=True)


def _discover_voxels(path: Path) -> list[RawShape]:
    with np.load(path) as z:
        files = set(z.files)
        labels = {split: z[f"y_{split}"] for split in ("train", "test") if f"y_{split}" in files}
    shapes = []
    for split in ("train", "test"):
        if f"X_{split}" not in files:
            continue
        count = len(_voxel_split(str(path), split)[0])
        y = labels.get(split)
        for i in range(count):
            cat = MODELNET10_CLASSES[int(y[i])] if y is not None and 0 <= int(y[i]) < len(MODELNET10_CLASSES) else None
            shapes.append(RawShape(f"{cat or 'grid'}_{split}_{i:04d}", "voxel", str(path), (split, i), cat, split))
    if not shapes:
        raise InputError(f"{path}: no X_train / X_test voxel arrays")
    return shapes


# --- Sweet Home 3D --------------------------------------------------------------------------------


def _read_catalog(archive: zipfile.ZipFile) -> list[dict[str, str]]:
    text = archive.read("PluginFurnitureCatalog.properties").decode("latin-1")
    entries: dict[int, dict[str, str]] = {}
    for line in text.splitlines():
        m = re.match(r"\s*([A-Za-z]+)#(\d+)\s*=\s*(.*)$", line)
        if m:
            entries.setdefault(int(m.group(2)), {})[m.group(1)] = m.group(3).strip()
    return [entries[i] for i in sorted(entries) if "model" in entries[i]]


def _extract_model(archive_path: str, member: str, tmp: str) -> Path:
    """Extract a model's folder (the OBJ and its materials) and return the OBJ's path."""
    folder = member.rsplit("/", 1)[0] + "/" if "/" in member else ""
    with zipfile.ZipFile(archive_path) as z:
        for name in z.namelist():
            if name.startswith(folder) and not name.endswith("/"):
                z.extract(name, tmp)
    return Path(tmp) / member


def _discover_sh3d(paths: list[Path]) -> list[RawShape]:
    shapes = []
    for path in paths:
        with zipfile.ZipFile(path) as z:
            for entry in _read_catalog(z):
                member = entry["model"].lstrip("/")
                if Path(member).suffix.lower() not in _MESH_EXT:
                    continue
                shapes.append(RawShape(Path(member).stem, "sh3d", str(path), member, entry.get("category")))
    return shapes


# --- mesh folders ---------------------------------------------------------------------------------


def _discover_mesh_folder(root: Path) -> list[RawShape]:
    shapes = []
    for path in sorted(p for p in root.rglob("*") if p.suffix.lower() in _MESH_EXT and p.is_file()):
        rel = path.relative_to(root).parts
        split = category = None
        if len(rel) >= 3 and rel[-2] in ("train", "test", "val"):
            split, category = rel[-2], rel[-3]  # ModelNet: <class>/<split>/<name>.off
        elif len(rel) >= 2:
            category = rel[-2]
        shapes.append(RawShape(path.stem, "mesh", str(path), None, category, split))
    return shapes


def _safe(name: str) -> str:
    return re.sub(r"[^\w.+-]", "_", name).lstrip(".") or "shape"


def _unique_names(shapes: list[RawShape]) -> list[RawShape]:
    """Folder names must be file-system safe and unique: a repeated stem gets its category (then a
    counter) prefixed. Sanitised first, so that names differing only in unsafe characters collide here."""
    stems = [_safe(s.name) for s in shapes]
    counts: dict[str, int] = {}
    for stem in stems:
        counts[stem] = counts.get(stem, 0) + 1
    seen: set[str] = set()
    out = []
    for s, stem in zip(shapes, stems):
        base = stem if counts[stem] == 1 else _safe(f"{s.category or 'shape'}-{stem}")
        name, k = base, 1
        while name in seen:
            name, k = f"{base}-{k}", k + 1
        seen.add(name)
        out.append(RawShape(name, s.kind, s.source, s.key, s.category, s.split))
    return out


def discover(source: str | os.PathLike[str], *, seed: int = 0) -> list[RawShape]:
    """Every shape of ``source`` (see the module docstring), with unique file-system-safe names."""
    text = os.fspath(source)
    if text == "procedural" or text.startswith("procedural:"):
        count = text.split(":", 1)[1] if ":" in text else "64"
        if not count.isdigit() or int(count) < 1:
            raise InputError(f"{text}: write procedural:N with a positive number of shapes N")
        families = [f for f, fam in SHAPE_FAMILIES.items() if not fam.symmetric]
        picks = [(families[i % len(families)], seed + i) for i in range(int(count))]
        return [RawShape(f"{fam}-{s:05d}", "procedural", "procedural", (fam, s), fam) for fam, s in picks]
    path = Path(text)
    if not path.exists():
        raise InputError(f"{path}: no such file or folder")
    if path.is_file() and path.suffix.lower() == ".npz":
        shapes = _discover_voxels(path)
    elif path.is_file() and path.suffix.lower() == ".sh3f":
        shapes = _discover_sh3d([path])
    elif path.is_dir() and list(path.glob("*.sh3f")):
        shapes = _discover_sh3d(sorted(path.glob("*.sh3f")))
    elif path.is_dir():
        shapes = _discover_mesh_folder(path)
    elif path.suffix.lower() in _MESH_EXT:
        shapes = [RawShape(path.stem, "mesh", str(path))]
    else:
        raise InputError(f"{path}: not a mesh, a mesh folder, a voxel .npz or a Sweet Home 3D .sh3f library")
    if not shapes:
        raise InputError(f"{path}: no shapes found")
    return _unique_names(shapes)
