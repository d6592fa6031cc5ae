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
import shutil
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from multiprocessing import get_context
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ..errors import InputError
from .sampling import evenly_spaced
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
        if not 8 <= self.resolution <= 512:
            raise InputError(f"resolution must lie in [8, 512] (memory grows with its cube), got {self.resolution}")
        if not 0.0 <= self.padding < 1.0 or self.query_padding < 0.0:
            raise InputError(f"padding must lie in [0, 1) and query_padding be >= 0, got {self.padding}, {self.query_padding}")


def _shape_rng(cfg: PrepareConfig, name: str) -> np.random.Generator:
    digest = int.from_bytes(hashlib.sha256(name.encode()).digest()[:8], "little")
    return np.random.default_rng([cfg.seed, digest])


def label_shape(raw: RawShape, cfg: PrepareConfig) -> tuple[ShapeRecord, bool]:
    """Sample and label one shape: ``(record, repaired)``. Raises :class:`InputError` to reject it."""
    import trimesh

    from .watertight import ensure_watertight, occupancy

    rng = _shape_rng(cfg, raw.name)
    mesh = raw.load_mesh()
    repaired = False
    if raw.kind != "procedural":  # procedural meshes are watertight by construction
        mesh = ensure_watertight(mesh, resolution=cfg.resolution, name=raw.name)
        repaired = mesh.metadata.get("repair") == "voxel"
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
    queries = queries.astype(np.float16).astype(np.float64)  # label what is stored (OccNet: float16)
    if raw.kind == "procedural":  # exact: the analytic solid (in its own unit-cube frame)
        occ = procedural_shape(*raw.key).contains(queries * scale + loc)
    else:
        occ = occupancy(mesh, queries, check=False)  # ensure_watertight has checked the mesh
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
        meta = {"name": raw.name, "category": raw.category, "split": raw.split, "source": raw.source, "repaired": repaired}
        write_occnet_shape(Path(out) / raw.name, record, meta)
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
    split: str | None = None,
    progress: bool = True,
) -> PrepareReport:
    """Convert ``source`` (see :func:`~equivreg.data.sources.discover`) into OccNet folders under ``out``.

    ``split`` keeps one split of sources that have them (ModelNet); ``limit`` takes that many shapes
    evenly spread over the source. Resumable: complete shape folders are skipped (a folder with other settings in its
    ``prepare_config.json`` is refused). Writes ``rejected.csv`` (name, reason) and the split lists
    ``train.lst`` / ``test.lst`` (OccNet's) for the shapes that have a split.
    """
    cfg = cfg or PrepareConfig()
    if limit is not None and limit < 1:
        raise InputError(f"limit must be positive, got {limit}")
    shapes = [s for s in discover(source, seed=cfg.seed) if split is None or s.split == split]
    if not shapes:
        raise InputError(f"{source}: no shapes in split {split!r}")
    shapes = [shapes[i] for i in evenly_spaced(len(shapes), limit)]
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_config(out, cfg)
    for stale in out.glob(".*.*"):  # temporary folders of writes that were killed
        if stale.is_dir():
            shutil.rmtree(stale, ignore_errors=True)
    report = PrepareReport()
    todo = []
    for raw in shapes:
        if is_occnet_shape(out / raw.name):
            report.skipped.append(raw.name)
        else:
            todo.append(raw)
    workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
    with tqdm(total=len(todo), desc="prepare", unit="shape", disable=None if progress else True) as bar:
        for res in _run(todo, str(out), cfg, workers):
            _record(report, res)
            bar.update()
    with open(out / "rejected.csv", "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["name", "reason"])
        w.writerows(report.rejected)
    _write_split_lists(out)
    return report


def _check_config(out: Path, cfg: PrepareConfig) -> None:
    """Resuming with other settings would mix two kinds of data in one folder: refuse."""
    path = out / "prepare_config.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError:
            old = None
        if old != asdict(cfg):
            raise InputError(f"{out}: prepared with other settings ({path}); use the same settings or another --out")
    else:
        path.write_text(json.dumps(asdict(cfg), indent=2))


def _run(todo: list[RawShape], out: str, cfg: PrepareConfig, workers: int) -> Iterator[tuple[str, str, str]]:
    """Results of :func:`_work` for every shape. In worker processes, a worker that dies (a crash in
    a native library, the OOM killer) breaks the pool: the shapes in flight are then retried one per
    fresh process, the one that dies again is rejected, and the rest go on in a new pool."""
    if workers == 1:
        for raw in todo:
            yield _work(raw, out, cfg)
        return
    spawn = get_context("spawn")
    queue = list(reversed(todo))
    while queue:
        suspects: list[RawShape] = []
        with ProcessPoolExecutor(workers, mp_context=spawn) as pool:
            running = {}
            while (queue or running) and not suspects:
                while queue and len(running) < 2 * workers:
                    raw = queue.pop()
                    running[pool.submit(_work, raw, out, cfg)] = raw
                done, _ = wait(running, return_when=FIRST_COMPLETED)
                for fut in done:
                    raw = running.pop(fut)
                    try:
                        yield fut.result()
                    except BrokenProcessPool:
                        suspects.append(raw)
            suspects.extend(running.values())
        for raw in suspects:
            with ProcessPoolExecutor(1, mp_context=spawn) as alone:
                try:
                    yield alone.submit(_work, raw, out, cfg).result()
                except BrokenProcessPool:
                    yield raw.name, "rejected", "its worker process died (a crash in a native library, or out of memory)"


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
