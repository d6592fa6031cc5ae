"""The training's held-out rotation errors shape by shape, for any weights (a learning curve's mean hides the spread).

    .venv/bin/python benchmarks/heldout_errors.py training/tiny-bal-f/config.toml tiny init:tiny runs/tiny-bal-f/last.pt

The config's held-out split (``data.val_fraction``, ``seed``) and validation pairs (``val.shapes``,
``val.points``; the trainer's seeds): the paper's closed form (Kabsch of the features) of resampled
pairs, as ``Trainer.validate`` scores it. Prints mean, median, the shares under 5° / 15° and over 90°,
and every error sorted.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import torch

from equivreg.data.datasets import ConcatShapes, ShapeSubset, open_dataset
from equivreg.data.loaders import PairSamples
from equivreg.geometry import rotation_error_deg
from equivreg.models import UntrainedModelWarning, load_model
from equivreg.train.config import load_config
from equivreg.train.trainer import VAL_PAIR_SEED, _source_split, _split_shapes  # the trainer's own split


def heldout_pairs(config: str) -> PairSamples:
    cfg = load_config(config)
    parts = [open_dataset(src, split=_source_split(src, cfg.data.split)) for src in cfg.data.sources]
    _, val = _split_shapes(parts[0] if len(parts) == 1 else ConcatShapes(parts), cfg.data.val_fraction, cfg.seed)
    shapes = ShapeSubset(val, list(range(min(cfg.val.shapes, len(val)))))
    return PairSamples(shapes, n_points=cfg.val.points, n_queries=1, noise=0.0, seed=VAL_PAIR_SEED)


def errors(weights: str, pairs: PairSamples) -> np.ndarray:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UntrainedModelWarning)
        model = load_model(weights).eval().float()
    out = []
    with torch.no_grad():
        for i in range(len(pairs)):
            p = {k: t.unsqueeze(0) for k, t in pairs[i].items()}
            est = model.align(model.encode(p["source_points"].float()), model.encode(p["target_points"].float()))
            out.append(float(rotation_error_deg(est.rotation, p["rotation"].to(est.rotation.dtype))[0]))
    return np.array(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="a training config (its data and held-out split)")
    ap.add_argument("weights", nargs="+", help="weights names, init:PRESET or checkpoint paths")
    a = ap.parse_args()
    pairs = heldout_pairs(a.config)
    for w in a.weights:
        e = errors(w, pairs)
        print(f"{w}: mean {e.mean():.1f}°, median {np.median(e):.1f}°, < 5°: {np.mean(e < 5):.2f}, "
              f"< 15°: {np.mean(e < 15):.2f}, > 90°: {np.mean(e > 90):.2f} ({len(e)} pairs)")
        print("   ", np.round(np.sort(e)).astype(int).tolist())


if __name__ == "__main__":
    main()
