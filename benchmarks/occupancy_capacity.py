"""Can a preset's encoder + decoder learn occupancy at all? Occupancy only, a few training shapes,
a fixed learning rate: IoU (logits > 0, uniform queries) on those shapes and on held-out ones, and the
conditioning of ``Q`` (s3/s1), every ``--every`` steps.

    .venv/bin/python benchmarks/occupancy_capacity.py [--data data/mn10vox] [--preset tiny] [--shapes 8]
                                                     [--steps 300] [--lr 1e-3] [--balanced] [--conditioning W] [--smoke]

Data: ``equivreg prepare ../shared/data/modelnet10_voxels/modelnet10_vox32.npz --split train --out data/mn10vox``.
Held-out shapes are the last 16 of the split (never trained on here). One thread, seeded.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
import torch

from equivreg.data.datasets import ShapeSubset, open_dataset
from equivreg.data.loaders import OccupancySamples
from equivreg.models import DECODER_PRESETS, ENCODER_PRESETS, EquivRegModel
from equivreg.train.losses import conditioning_loss, occupancy_iou, occupancy_loss

POINTS, QUERIES, EVAL_QUERIES, HELD_OUT = 512, 1024, 2048, 16


@torch.no_grad()
def evaluate(model: EquivRegModel, shapes) -> tuple[float, float, float]:
    """Mean IoU, occupied fraction of the queries and s3/s1 of ``Q`` over ``shapes`` (a fixed draw)."""
    samples = OccupancySamples(shapes, n_points=POINTS, n_queries=EVAL_QUERIES, noise=0.0, seed=999)
    model.eval()
    batch = [samples[i] for i in range(len(shapes))]
    points, queries = torch.stack([b["points"] for b in batch]), torch.stack([b["queries"] for b in batch])
    occupancy = torch.stack([b["occupancy"] for b in batch])
    q = model.encode(points)
    iou = occupancy_iou(model.occupancy_logits(queries, q), occupancy).mean()
    sv = torch.linalg.svdvals(q.double())
    model.train()
    return float(iou), float(occupancy.mean()), float((sv[:, 2] / sv[:, 0]).mean())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="data/mn10vox")
    ap.add_argument("--preset", default="tiny", choices=sorted(ENCODER_PRESETS))
    ap.add_argument("--shapes", type=int, default=8, help="training shapes (the first of the split)")
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--every", type=int, default=100)
    ap.add_argument("--lr", type=float, default=1e-3)
    ap.add_argument("--batch", type=int, default=8)
    ap.add_argument("--balanced", action="store_true", help="the balanced BCE (occupancy_balanced)")
    ap.add_argument("--conditioning", type=float, default=0.0, metavar="W",
                    help="add W x the conditioning hinge on Q (train.conditioning_loss; s3/s1 kept >= 0.25)")
    ap.add_argument("--smoke", action="store_true", help="2 shapes, 2 steps (checks that the script runs)")
    a = ap.parse_args()
    if a.smoke:
        a.shapes, a.steps, a.every = 2, 2, 1
    torch.manual_seed(0)
    torch.set_num_threads(1)
    ds = open_dataset(a.data, split="train")
    train = ShapeSubset(ds, list(range(a.shapes)))
    held = ShapeSubset(ds, list(range(len(ds) - HELD_OUT, len(ds))))
    model = EquivRegModel(ENCODER_PRESETS[a.preset], DECODER_PRESETS[a.preset])
    opt = torch.optim.Adam(model.parameters(), lr=a.lr)
    samples = OccupancySamples(train, n_points=POINTS, n_queries=QUERIES, noise=0.0, seed=1)
    t0 = time.perf_counter()
    print("step  train IoU (occupied)  held-out IoU (occupied)  s3/s1 train  seconds")
    for step in range(a.steps + 1):
        if step % a.every == 0:
            (ti, tf, ts), (hi, hf, _) = evaluate(model, train), evaluate(model, held)
            print(f"{step:5d}  {ti:.3f} ({tf:.3f})          {hi:.3f} ({hf:.3f})             {ts:.4f}       {time.perf_counter() - t0:.0f}", flush=True)
        if step == a.steps:
            break
        samples.set_epoch(step)
        idx = np.random.default_rng(step).choice(a.shapes, size=min(a.batch, a.shapes), replace=False)
        items = [samples[int(i)] for i in idx]
        b = {k: torch.stack([x[k] for x in items]) for k in ("points", "queries", "occupancy")}
        q = model.encode(b["points"])
        loss = occupancy_loss(model.occupancy_logits(b["queries"], q), b["occupancy"], a.balanced)
        if a.conditioning:
            loss = loss + a.conditioning * conditioning_loss(q)
        opt.zero_grad()
        loss.backward()
        opt.step()


if __name__ == "__main__":
    main()
