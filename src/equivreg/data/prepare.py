"""``equivreg prepare``: turn any source of shapes into OccNet-format training data.

Per shape: load the mesh → repair it into a watertight one if needed (voxel flood fill + marching
cubes) → normalise (OccNet) → sample the surface with normals → sample queries → label them with an
inside test (exact for procedural shapes; ray casting on the watertight mesh otherwise) → write
atomically. Shapes already complete in the output folder are skipped, so an interrupted run resumes.
"""

from __future__ import annotations

import csv
import hashlib
import json
import os
from concurrent.futures import ProcessPoolExecutor
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..errors import InputError
from .occnet import ShapeRecord, is_occnet_shape, occnet_normalization, write_occnet_shape
from .shapes import procedural_shape
from .sources import RawShape, discover

__all__ = ["PrepareConfig", "PrepareReport", "label_shape", "prepare"]


@dataclass(frozen=True)
class PrepareConfig:
    """How shapes are sampled and labelled (defaults follow OccNet where it has one)."""

    surface_points: int = 10_000
    query_points: int = 20_000  # uniform in the padded cube
    near_surface_points: int = 0  # surface samples displaced by N(0, near_surface_sigma²)
    near_surface_sigma: float = 0.01
    padding: float = 0.0  # bounding-box padding of the normalisation (OccNet's bbox_padding)
    query_padding: float = 0.1  # queries in [-(1 + q)/2, (1 + q)/2]³ (OccNet's points_padding)
    resolution: int = 64  # voxel resolution of the watertight repair
    seed: int = 0

    def __post_init__(self) -> None:
        if min(self.surface_points, self.query_points) < 1 or self.near_surface_points < 0:
            raise InputError("surface_points and query_points must be positive, near_surface_points >= 0")
        if self.resolution < 8:
            raise InputError(f"resolution must be >= 8, got {self.resolution}")
        if not 0.0 <= self.padding < 1.0 or self.query_padding < 0.0:
            raise InputError(f"padding must lie in [0, 1) and query_padding be >= 0, got {self.padding}, {self.query_padding}")


def _shape_rng(cfg: PrepareConfig, name: str) -> np.random.Generator:
    digest = int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")
    return np.random.default_rng([cfg.seed, digest])


def label_shape(raw: RawShape, cfg: PrepareConfig) -> tuple[ShapeRecord, bool]:
    """Sample and label one shape: ``(record, repaired)``. Raises :class:`InputError` to reject it."""
    import trimesh

    from .watertight import is_watertight, make_watertight, occupancy

    rng = _shape_rng(cfg, raw.name)
    mesh = raw.load_mesh()
    if not np.isfinite(mesh.vertices).all():
        raise InputError(f"{raw.name}: non-finite vertex coordinates")
    repaired = False
    if raw.kind != "procedural" and not is_watertight(mesh):
        mesh = make_watertight(mesh, resolution=cfg.resolution)
        repaired = True
    lo, hi = mesh.bounds
    loc, scale = occnet_normalization(lo, hi, cfg.padding)
    mesh = mesh.copy().apply_translation(-loc).apply_scale(1.0 / scale)

    surface, faces = trimesh.sample.sample_surface(mesh, cfg.surface_points, seed=rng)
    normals = mesh.face_normals[faces]
    box = 1.0 + cfg.query_padding
    queries = box * (rng.random((cfg.query_points, 3)) - 0.5)
    if cfg.near_surface_points:
        near, _ = trimesh.sample.sample_surface(mesh, cfg.near_surface_points, seed=rng)
        queries = np.concatenate([queries, near + cfg.near_surface_sigma * rng.normal(size=near.shape)])
    if raw.kind == "procedural":  # exact: the analytic solid (in its own unit-cube frame)
        shape = procedural_shape(*raw.key)
        occ = shape.contains(queries * scale + loc)
    else:
        occ = occupancy(mesh, queries)
    if not occ.any():
        raise InputError(f"{raw.name}: no query point falls inside the shape (empty or flat geometry)")
    record = ShapeRecord(raw.name, np.asarray(surface), np.asarray(normals), queries, occ, loc, scale, raw.category, raw.split)
    return record, repaired


@dataclass
class PrepareReport:
    written: list[str] = field(default_factory=list)
    skipped: list[str] = field(default_factory=list)  # already complete
    repaired: list[str] = field(default_factory=list)
    rejected: list[tuple[str, str]] = field(default_factory=list)  # (name, reason)

    def summary(self) -> str:
        return (
            f"{len(self.written)} written ({len(self.repaired)} repaired to watertight), "
            f"{len(self.skipped)} already done, {len(self.rejected)} rejected"
        )


def _work(raw: RawShape, out: str, cfg: PrepareConfig) -> tuple[str, str, str]:
    """Worker: ``(name, status, reason)`` with status written | repaired | rejected."""
    try:
        record, repaired = label_shape(raw, cfg)
        folder = Path(out) / raw.name
        write_occnet_shape(folder, record)
        meta = {"name": raw.name, "category": raw.category, "split": raw.split, "source": raw.source, "repaired": repaired}
        (folder / "meta.json").write_text(json.dumps(meta))
        return raw.name, "repaired" if repaired else "written", ""
    except InputError as exc:
        return raw.name, "rejected", str(exc)
    except Exception as exc:  # a broken file must not stop a long run: report it
        return raw.name, "rejected", f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"


def prepare(
    source: str | os.PathLike[str],
    out: str | os.PathLike[str],
    cfg: PrepareConfig | None = None,
    *,
    workers: int | None = None,
    limit: int | None = None,
    progress: bool = True,
) -> PrepareReport:
    """Convert ``source`` (see :func:`~equivreg.data.sources.discover`) into OccNet folders under ``out``.

    Resumable: complete shape folders are skipped. Writes ``rejected.csv`` (name, reason) and the
    split lists ``train.lst`` / ``test.lst`` (OccNet's) for the shapes that have a split.
    """
    cfg = cfg or PrepareConfig()
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    shapes = discover(source, seed=cfg.seed)[:limit]
    report = PrepareReport()
    todo = []
    for raw in shapes:
        if is_occnet_shape(out / raw.name):
            report.skipped.append(raw.name)
        else:
            todo.append(raw)
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    bar = tqdm(total=len(todo), desc="prepare", unit="shape", disable=None if progress else True)
    with bar:
        if workers == 1:
            for raw in todo:
                _record(report, _work(raw, str(out), cfg))
                bar.update()
        else:
            with ProcessPoolExecutor(workers, mp_context=get_context("spawn")) as pool:
                for res in pool.map(_work, todo, [str(out)] * len(todo), [cfg] * len(todo), chunksize=1):
                    _record(report, res)
                    bar.update()
    with open(out / "rejected.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["name", "reason"])
        w.writerows(report.rejected)
    _write_split_lists(out)
    (out / "prepare_config.json").write_text(json.dumps(asdict(cfg), indent=2))
    return report


def _record(report: PrepareReport, res: tuple[str, str, str]) -> None:
    name, status, reason = res
    if status == "rejected":
        report.rejected.append((name, reason))
        return
    report.written.append(name)
    if status == "repaired":
        report.repaired.append(name)


def _write_split_lists(out: Path) -> None:
    splits: dict[str, list[str]] = {}
    for meta_path in sorted(out.glob("*/meta.json")):
        meta = json.loads(meta_path.read_text())
        if meta.get("split") and is_occnet_shape(meta_path.parent):
            splits.setdefault(meta["split"], []).append(meta["name"])
    for split, names in splits.items():
        (out / f"{split}.lst").write_text("\n".join(names) + "\n")
