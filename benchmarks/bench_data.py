"""Data pipeline speed: ``prepare`` shapes/s per source kind, and training-loader samples/s.

    .venv/bin/python benchmarks/bench_data.py [--shapes 16] [--workers 2] [--smoke] [--json OUT]

Sources: procedural shapes (exact labels), the same shapes as mesh files (ray-cast labels),
ModelNet10 voxel grids (marching cubes + ray casting; needs ../shared/data) and Sweet Home 3D
furniture (watertight repair; needs ``apt-get install sweethome3d-furniture``). Loaders: stage-1
(`OccupancySamples`) and stage-2 (`PairSamples`) batches from prepared shapes, with 0 and N workers.
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

from equivreg.data import OccNetDataset, OccupancySamples, PairSamples, PrepareConfig, RandomCounts, make_loader, prepare
from equivreg.data.shapes import procedural_shape
from equivreg.data.sources import discover

ROOT = Path(__file__).resolve().parents[1]
SHARED = ROOT / ".." / "shared" / "data"
SH3D = Path("/usr/share/sweethome3d/furniture")


def time_prepare(source, out: Path, cfg: PrepareConfig, workers: int, limit: int) -> dict:
    t = time.perf_counter()
    report = prepare(source, out, cfg, workers=workers, limit=limit, progress=False)
    dt = time.perf_counter() - t
    done = len(report.written) + len(report.rejected)
    return {"shapes": done, "seconds": dt, "shapes_per_s": done / dt, "repaired": len(report.repaired), "rejected": len(report.rejected)}


def time_loader(samples, batch_size: int, workers: int, collate, batches: int) -> float:
    loader = make_loader(samples, batch_size, workers=workers, collate=collate, drop_last=False)
    t, n = time.perf_counter(), 0
    while n < batches * batch_size:
        for batch in loader:
            n += len(batch["index"])
            if n >= batches * batch_size:
                break
    return n / (time.perf_counter() - t)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--shapes", type=int, default=16)
    p.add_argument("--workers", type=int, default=2)
    p.add_argument("--smoke", action="store_true", help="tiny run that only checks the script works")
    p.add_argument("--json")
    args = p.parse_args()
    n = 2 if args.smoke else args.shapes
    cfg = PrepareConfig(surface_points=2000 if args.smoke else 10_000, query_points=2000 if args.smoke else 20_000)
    rows = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        rows["procedural (exact labels)"] = time_prepare(f"procedural:{n}", tmp / "proc", cfg, args.workers, n)
        meshes = tmp / "meshes"
        meshes.mkdir()
        for raw in discover(f"procedural:{n}"):
            procedural_shape(*raw.key).mesh.export(meshes / f"{raw.name}.off")
        rows["mesh files (ray-cast labels)"] = time_prepare(meshes, tmp / "mesh_out", cfg, args.workers, n)
        vox = SHARED / "modelnet10_voxels" / "modelnet10_vox32.npz"
        if vox.is_file():
            rows["ModelNet10 voxels 32³"] = time_prepare(vox, tmp / "vox_out", cfg, args.workers, n)
        if SH3D.is_dir():
            rows["Sweet Home 3D (repair at 64³)"] = time_prepare(SH3D, tmp / "sh3d_out", cfg, args.workers, n)

        shapes = OccNetDataset(tmp / "proc")
        stage1 = OccupancySamples(shapes, n_points=1024, n_queries=2048)
        stage2 = PairSamples(shapes, n_points=1200, n_queries=2048)
        counts = RandomCounts({"source_points": (400, 1200), "target_points": (400, 1200)})
        loaders = {}
        for workers in sorted({0, args.workers}):
            loaders[f"stage 1, {workers} workers"] = time_loader(stage1, 8, workers, None, 2 if args.smoke else 8)
            loaders[f"stage 2, {workers} workers"] = time_loader(stage2, 8, workers, counts, 2 if args.smoke else 8)

    print(f"prepare ({cfg.surface_points} surface points, {cfg.query_points} queries per shape, {args.workers} workers)")
    print("| source | shapes | shapes/s | repaired | rejected |")
    print("|---|---|---|---|---|")
    for name, r in rows.items():
        print(f"| {name} | {r['shapes']} | {r['shapes_per_s']:.2f} | {r['repaired']} | {r['rejected']} |")
    print("\nloaders (batch 8, from prepared shapes)")
    print("| loader | samples/s |")
    print("|---|---|")
    for name, v in loaders.items():
        print(f"| {name} | {v:.1f} |")
    if args.json:
        Path(args.json).write_text(json.dumps({"prepare": rows, "loaders": loaders}, indent=2))


if __name__ == "__main__":
    main()
