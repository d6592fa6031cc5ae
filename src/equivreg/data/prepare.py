"""``equivreg prepare``: turn any source of shapes into OccNet-format training data.

Per shape: load the mesh → repair it into a watertight one if needed (voxel flood fill + marching
cubes) → normalise (OccNet) → sample the surface with normals → sample queries → label them with an
inside test (exact for procedural shapes; ray casting on the watertight mesh otherwise) → write
atomically. Shapes already complete in the output folder are skipped, so an interrupted run resumes.
"""

from __future__ import annotations

import contextlib
import csv
import ctypes
import hashlib
import json
import multiprocessing
import os
import signal
import sys
import threading
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from .._files import atomic_write, folder_lock, atomic_write_text
from ..errors import InputError
from .occnet import (
    ShapeRecord,
    is_occnet_shape,
    occnet_normalization,
    remove_interrupted_writes,
    write_occnet_shape,
    written_by_equivreg,
)
from .sampling import evenly_spaced
from .shapes import procedural_shape
from .sources import RawShape, discover

__all__ = ["PrepareConfig", "PrepareReport", "label_shape", "prepare"]

#: Keys of the ``meta.json`` prepare writes into every shape folder.
_META_KEYS = ("name", "category", "split", "source", "repaired")
_PR_SET_PDEATHSIG = 1  # from <linux/prctl.h>: ask the kernel for a signal when the parent dies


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
    """Worker: ``(name, status, reason)`` with status written | repaired | rejected | unwritable."""
    try:
        record, repaired = label_shape(raw, cfg)
    except InputError as exc:
        return raw.name, "rejected", str(exc)
    except Exception as exc:  # a broken file must not stop a long run: report it
        return raw.name, "rejected", f"{type(exc).__name__}: {str(exc).splitlines()[0] if str(exc) else ''}"
    folder = Path(out) / raw.name
    meta = dict(zip(_META_KEYS, (raw.name, raw.category, raw.split, raw.source, repaired)))
    try:
        write_occnet_shape(folder, record, meta, replaceable=_prepared_here)
    except InputError as exc:  # a foreign folder of that name appeared meanwhile
        return raw.name, "rejected", str(exc)
    except OSError as exc:  # no shape will fare better (disk full, permissions): stop the run
        return raw.name, "unwritable", _cannot_write(exc, folder)
    return raw.name, "repaired" if repaired else "written", ""


def _prepared_here(folder: Path) -> bool:
    """True when prepare wrote ``folder``: it carries write_occnet_shape's marker, or (folders of
    versions before the marker) it holds prepare's ``meta.json`` naming it."""
    if written_by_equivreg(folder):
        return True
    try:
        meta = json.loads((folder / "meta.json").read_text())
    except (OSError, ValueError):
        return False
    return isinstance(meta, dict) and set(meta) == set(_META_KEYS) and meta["name"] == folder.name


def _cannot_write(exc: OSError, path: Path) -> str:
    """One line naming the file an OSError is about (``path`` when it names none)."""
    return f"{exc.filename or path}: cannot write ({exc.strerror or exc})"


@contextlib.contextmanager
def _writing(out: Path) -> Iterator[None]:
    """Turn an OSError while writing into ``out`` into a one-line :class:`InputError`."""
    try:
        yield
    except OSError as exc:
        raise InputError(_cannot_write(exc, out)) from None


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
    evenly spread over the source. ``out/.lock`` keeps a second ``prepare`` out of the folder while this
    one runs. Resumable: complete shape folders are skipped (a folder with other settings in its
    ``prepare_config.json`` is refused). Writes ``rejected.csv`` (name, reason) and the split lists
    ``train.lst`` / ``test.lst`` (OccNet's) for the shapes that have a split, each atomically.

    Removes or replaces only what it can prove it wrote: a shape whose folder exists without that
    proof is rejected, and a folder not prepared before must not hold files of prepare's names.
    """
    cfg = cfg or PrepareConfig()
    if limit is not None and limit < 1:
        raise InputError(f"limit must be positive, got {limit}")
    shapes = [s for s in discover(source, seed=cfg.seed) if split is None or s.split == split]
    if not shapes:
        raise InputError(f"{source}: no shapes in split {split!r}")
    shapes = [shapes[i] for i in evenly_spaced(len(shapes), limit)]
    out = Path(out)
    if os.path.lexists(out) and not out.is_dir():
        raise InputError(f"{out} exists and is not a folder; choose another --out")
    with _writing(out):
        out.mkdir(parents=True, exist_ok=True)
    with folder_lock(out, "equivreg prepare"):  # a second prepare would clean the first one's temporaries
        with _writing(out):
            _claim(out, cfg, {s.split for s in shapes if s.split})
            remove_interrupted_writes(out)
        report = PrepareReport()
        todo = _plan(shapes, out, report)
        workers = max(1, min(workers or os.cpu_count() or 1, len(todo) or 1))
        with tqdm(total=len(todo), desc="prepare", unit="shape", disable=None if progress else True) as bar:
            with contextlib.closing(_run(todo, str(out), cfg, workers)) as results:
                for res in results:
                    _record(report, res)
                    bar.update()
        with _writing(out):
            with atomic_write(out / "rejected.csv", newline="") as f:
                w = csv.writer(f)
                w.writerow(["name", "reason"])
                w.writerows(report.rejected)
            _write_split_lists(out)
    return report


def _claim(out: Path, cfg: PrepareConfig, splits: set[str]) -> None:
    """Refuse a folder prepared with other settings (two kinds of data would mix) and, in a folder
    not prepared before, files of the names prepare writes; then record the settings."""
    path = out / "prepare_config.json"
    if path.is_file():
        try:
            old = json.loads(path.read_text())
        except json.JSONDecodeError:
            old = None
        if old != asdict(cfg):
            raise InputError(f"{out}: prepared with other settings ({path}); use the same settings or another --out")
        return
    ours = ["rejected.csv", *(f"{split}.lst" for split in sorted(splits))]
    foreign = [name for name in ours if os.path.lexists(out / name)]
    if foreign:
        raise InputError(f"{out}: holds {', '.join(foreign)} not written by equivreg prepare; move it or choose another --out")
    atomic_write_text(path, json.dumps(asdict(cfg), indent=2))


def _plan(shapes: list[RawShape], out: Path, report: PrepareReport) -> list[RawShape]:
    """The shapes still to write; complete folders of prepare are skipped, foreign ones rejected untouched."""
    todo = []
    for raw in shapes:
        folder = out / raw.name
        if not os.path.lexists(folder):
            todo.append(raw)
        elif not _prepared_here(folder):
            report.rejected.append((raw.name, f"{folder} exists and was not written by equivreg prepare; move it or choose another --out"))
        elif is_occnet_shape(folder):
            report.skipped.append(raw.name)
        else:
            todo.append(raw)
    return todo


def _run(todo: list[RawShape], out: str, cfg: PrepareConfig, workers: int) -> Iterator[tuple[str, str, str]]:
    """Results of :func:`_work` for every shape. In worker processes, a worker that dies (a crash in
    a native library, the OOM killer) breaks the pool: the shapes in flight are then retried one per
    fresh process, the one that dies again is rejected, and the rest go on in a new pool."""
    if workers == 1:
        for raw in todo:
            yield _work(raw, out, cfg)
        return
    queue = list(reversed(todo))
    while queue:
        suspects: list[RawShape] = []
        with _pool(workers) as pool:
            running = {}
            try:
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
            finally:  # also when the caller stops early: start no queued shape (the with waits for those in flight)
                pool.shutdown(wait=False, cancel_futures=True)
            suspects.extend(running.values())
        for raw in suspects:
            with _pool(1) as alone:
                try:
                    yield alone.submit(_work, raw, out, cfg).result()
                except BrokenProcessPool:
                    yield raw.name, "rejected", "its worker process died (a crash in a native library, or out of memory)"


def _pool(workers: int) -> ProcessPoolExecutor:
    """Fresh (spawned) worker processes that end when this process dies."""
    return ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"), initializer=_die_with_parent)


def _die_with_parent() -> None:
    """Pool initializer: end this worker as soon as its parent dies, even by SIGKILL, instead of
    computing on for nobody. On Linux the kernel kills it (prctl PR_SET_PDEATHSIG); elsewhere, or
    where that fails, :func:`_exit_with_parent` watches."""
    if sys.platform.startswith("linux"):
        try:
            armed = ctypes.CDLL(None).prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0) == 0
        except (OSError, AttributeError):  # no libc prctl (another C library)
            armed = False
        if armed:
            if not multiprocessing.parent_process().is_alive():  # it died before prctl took effect
                os._exit(1)
            return
    _exit_with_parent()


def _exit_with_parent() -> None:
    """Start a daemon thread that ends this spawned process when its parent dies (portable: it
    waits on multiprocessing's parent sentinel, a pipe or handle that the parent's death closes)."""
    parent = multiprocessing.parent_process()

    def watch() -> None:
        parent.join()
        os._exit(1)

    threading.Thread(target=watch, name="equivreg-exit-with-parent", daemon=True).start()


def _record(report: PrepareReport, res: tuple[str, str, str]) -> None:
    """Add one result of :func:`_work` to ``report``; an unwritable output ends the run."""
    name, status, reason = res
    if status == "unwritable":
        raise InputError(reason)
    if status == "rejected":
        report.rejected.append((name, reason))
        return
    report.written.append(name)
    if status == "repaired":
        report.repaired.append(name)


def _write_split_lists(out: Path) -> None:
    """``<split>.lst`` (OccNet's) for the complete shape folders prepare wrote into ``out``."""
    splits: dict[str, list[str]] = {}
    for meta_path in sorted(out.glob("*/meta.json")):
        folder = meta_path.parent
        if _prepared_here(folder) and is_occnet_shape(folder):
            meta = json.loads(meta_path.read_text())
            if meta.get("split"):
                splits.setdefault(meta["split"], []).append(meta["name"])
    for split, names in splits.items():
        atomic_write_text(out / f"{split}.lst", "\n".join(names) + "\n")
