"""Polished poses of partial pairs, saved for fitting and testing a learned judge of fit.

    .venv/bin/python benchmarks/judge_collect.py --out runs/judge [--crops 400] [--views 150] [--limit 40] [--workers 2]

Training pairs (seeded, from ModelNet10's *training* split only): ``--crops`` RPM-Net partial pairs of
``data/mn10vox`` surfaces (``equivreg prepare``; :func:`~equivreg.data.perturb.partial_pair`), and
``--views`` meshes of the voxel grids' training split, each giving one ``virtual-views`` and one
``scan-to-model`` pair (the suites' generators), and ``--scenes`` pairs of 7-Scenes frames ``SCENE_GAPS``
apart, both among the frames before the test frames (``SEVEN_SCENES_TEST_FROM``), 1024 points each.
Held out: the page's pairs at 180° (seed 0) of modelnet-partial ``--asymmetric``, virtual-views,
scan-to-model and 3dmatch (``--limit`` each), and ``tune-3dmatch``: 3DMatch pairs *off* the page (of
``OFF_PAGE`` seed 5's, those whose fragments the page's do not pair), for choosing ``JUDGE_OVERRIDE``.
Per pair one ``.npz`` under ``--out/<split>/``: both clouds, their normals, every polished pose of
``replay_partial.pair_poses`` (frame, search and FPFH-RANSAC starts, none pruned) with its rotation
error, and the true pose. An existing file is kept (the collection resumes).

    .venv/bin/python benchmarks/judge_collect.py --further runs/judge --out runs/judge-15 [--steps 10] [--from-step 5]

instead polishes every pose of a collection ``--steps`` more (the polish going on from step
``--from-step``, by default ``POLISH_STEPS``, as ``verify``'s ``JUDGED_STEPS`` do) into ``--out``: the
poses the judge is shown where no ICP follows.
"""

from __future__ import annotations

import argparse
import warnings
from multiprocessing import Pool
from pathlib import Path

import numpy as np
import torch

from equivreg.cloud import estimate_normals, point_spacing
from equivreg.data.sources import discover
from equivreg.data.perturb import adjacent_frames_pair
from equivreg.data.scans import SEVEN_SCENES_TEST_FROM, SevenScenesSequence
from equivreg.evaluate.benchmark import MODELNET10_VOXELS, Case, _mesh_cases, _shift, _unit_mesh, data_root, make_cases
from equivreg.evaluate.metrics import rotation_errors
from equivreg.registration import defaults
from equivreg.registration.refine import _polish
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


#: Frame gaps of the training scene pairs: from near-full overlap to about a third (the test gaps are 1–45).
SCENE_GAPS = (5, 29)


def scene_cases(count: int, rng: np.random.Generator) -> list:
    """``count`` pairs of 7-Scenes redkitchen frames before the test frames, ``SCENE_GAPS`` apart, at 180°."""
    seq = SevenScenesSequence(data_root() / "7scenes_redkitchen_seq01")
    frames = [f for f in seq.frames if f < SEVEN_SCENES_TEST_FROM]
    pairs = [(i, j) for i in frames for j in frames if SCENE_GAPS[0] <= j - i <= SCENE_GAPS[1]]
    cases = []
    for k in rng.choice(len(pairs), min(count, len(pairs)), replace=False):
        pair = adjacent_frames_pair(seq, *pairs[k], rng, max_angle_deg=180.0, stride=2)
        cases.append(Case(_shift(pair, rng), 180.0, None, pair.source, f"frames-{pairs[k][0]}-{pairs[k][1]}", scan=True))
    return cases


#: ``tune-3dmatch``: the 3DMatch pairs of ``make_cases("3dmatch", (180,), limit=90, seed=5)`` less the page's.
OFF_PAGE = dict(limit=90, seed=5)


def off_page(limit: int) -> list:
    """3DMatch cases at 180° whose fragment pairs are not among the page's ``limit``."""
    page = {(c.category, c.pair.meta["fragments"]) for c in make_cases("3dmatch", (180.0,), limit=limit, seed=0)[0]}
    return [c for c in make_cases("3dmatch", (180.0,), **OFF_PAGE)[0] if (c.category, c.pair.meta["fragments"]) not in page]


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


def polish_further(job: tuple[Path, Path, int, int]) -> None:
    """A collected pair's poses (polished ``first_step`` steps) polished ``steps`` more, saved to ``out``."""
    path, out, steps, first_step = job
    if out.exists():
        return
    with np.load(path) as z:
        pair = dict(z)
    R, t, _ = _polish(pair["source"], pair["target"], pair["rotations"], translations=pair["translations"],
                      target_normals=pair["target_normals"], steps=steps, spacing=point_spacing(pair["target"]), prune=False,
                      first_step=first_step)
    pair.update(rotations=R, translations=t, errors=rotation_errors(R, np.broadcast_to(pair["rotation"], R.shape)))
    np.savez_compressed(out, **pair)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--out", default="runs/judge")
    ap.add_argument("--crops", type=int, default=400)
    ap.add_argument("--views", type=int, default=150)
    ap.add_argument("--scenes", type=int, default=0)
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--data", default="data/mn10vox")
    ap.add_argument("--seed", type=int, default=321)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--further", help="a collection whose poses to polish --steps more into --out (collects nothing)")
    ap.add_argument("--steps", type=int, default=defaults.JUDGED_STEPS)
    ap.add_argument("--from-step", type=int, default=defaults.POLISH_STEPS, help="how many steps --further's poses were polished")
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    if a.further:
        jobs = []
        for folder in sorted(p for p in Path(a.further).iterdir() if p.is_dir()):
            (Path(a.out) / folder.name).mkdir(parents=True, exist_ok=True)
            jobs += [(f, Path(a.out) / folder.name / f.name, a.steps, a.from_step) for f in sorted(folder.glob("*.npz"))]
        with Pool(a.workers) as pool:
            list(pool.imap_unordered(polish_further, jobs, chunksize=8))
        return
    rng = np.random.default_rng(a.seed)
    jobs = []
    for split, cases in (("test-partial", make_cases("modelnet-partial", (180.0,), limit=a.limit, seed=0, asymmetric=True)[0]),
                         ("test-views", make_cases("virtual-views", (180.0,), limit=a.limit, seed=0)[0]),
                         ("test-model", make_cases("scan-to-model", (180.0,), limit=a.limit, seed=0)[0]),
                         ("test-3dmatch", make_cases("3dmatch", (180.0,), limit=a.limit, seed=0)[0]),
                         ("tune-3dmatch", off_page(a.limit)),
                         ("train", training_cases(a.crops, a.data, rng) + view_cases(a.views, rng) + scene_cases(a.scenes, rng))):
        (Path(a.out) / split).mkdir(parents=True, exist_ok=True)
        jobs += [(Path(a.out) / split / f"{i:04d}.npz", c) for i, c in enumerate(cases)]
    with Pool(a.workers) as pool:
        list(pool.imap_unordered(save, jobs, chunksize=1))


if __name__ == "__main__":
    main()
