"""Polished poses of partial pairs, saved for fitting and testing a learned judge of fit.

    .venv/bin/python benchmarks/judge_collect.py --out runs/judge [--crops 400] [--views 150] [--limit 40] [--workers 2]

Training pairs (seeded, from ModelNet10's *training* split only): ``--crops`` RPM-Net partial pairs of
``data/mn10vox`` surfaces (``equivreg prepare``; :func:`~equivreg.data.perturb.partial_pair`), and
``--views`` meshes of the voxel grids' training split, each giving one ``virtual-views`` and one
``scan-to-model`` pair (the suites' generators). Held out: the page's pairs at 180° (seed 0) of
modelnet-partial ``--asymmetric``, virtual-views and scan-to-model (``--limit`` each).
Per pair one ``.npz`` under ``--out/<split>/``: both clouds, their normals, every polished pose of
``replay_partial.pair_poses`` (frame, search and FPFH-RANSAC starts, none pruned) and its rotation
error. An existing file is kept (the collection resumes).
"""

from __future__ import annotations

import argparse
import warnings
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import torch

from equivreg.cloud import estimate_normals
from equivreg.data.sources import discover
from equivreg.evaluate.benchmark import MODELNET10_VOXELS, _mesh_cases, _unit_mesh, data_root, make_cases
from ranker_partial import training_cases
from replay_partial import pair_poses


def view_cases(count: int, rng: np.random.Generator) -> list:
    raws = [s for s in discover(data_root() / MODELNET10_VOXELS) if s.split == "train"]
    cases = []
    for k in rng.choice(len(raws), count, replace=False):
        for suite in ("virtual-views", "scan-to-model"):
            try:
                cases += _mesh_cases(suite, _unit_mesh(raws[k]), raws[k].category, (180.0,), rng)
            except Exception as exc:  # an empty grid, or a view that missed the mesh
                print(f"skipped {raws[k].name}: {exc}")
    return cases


def save(job: tuple[Path, object]) -> None:
    path, case = job
    if path.exists():
        return
    torch.set_num_threads(1)
    warnings.simplefilter("ignore")
    R, err, _, t = pair_poses(case)
    src, tgt = case.pair.source, case.pair.target
    np.savez_compressed(path, source=src, target=tgt, source_normals=estimate_normals(src), target_normals=estimate_normals(tgt),
                        rotations=R, translations=t, errors=err, rotation=case.pair.rotation, translation=case.pair.translation)
    print(path, f"{len(R)} poses, best {err.min():.1f}°", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/judge")
    ap.add_argument("--crops", type=int, default=400)
    ap.add_argument("--views", type=int, default=150)
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--data", default="data/mn10vox")
    ap.add_argument("--seed", type=int, default=321)
    ap.add_argument("--workers", type=int, default=2)
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    rng = np.random.default_rng(a.seed)
    jobs = []
    for split, cases in (("test-partial", make_cases("modelnet-partial", (180.0,), limit=a.limit, seed=0, asymmetric=True)[0]),
                         ("test-views", make_cases("virtual-views", (180.0,), limit=a.limit, seed=0)[0]),
                         ("test-model", make_cases("scan-to-model", (180.0,), limit=a.limit, seed=0)[0]),
                         ("train", training_cases(a.crops, a.data, rng) + view_cases(a.views, rng))):
        (Path(a.out) / split).mkdir(parents=True, exist_ok=True)
        jobs += [(Path(a.out) / split / f"{i:04d}.npz", c) for i, c in enumerate(cases)]
    with Pool(a.workers) as pool:
        list(pool.imap_unordered(save, jobs, chunksize=1))


if __name__ == "__main__":
    main()
