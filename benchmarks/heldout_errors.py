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

from equivreg.models import UntrainedModelWarning, load_model
from equivreg.train.config import load_config
from equivreg.train.trainer import closed_form_errors, data_split, validation_pairs


def model(weights: str):  # noqa: ANN201
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UntrainedModelWarning)
        return load_model(weights).eval().float()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("config", help="a training config (its data and held-out split)")
    ap.add_argument("weights", nargs="+", help="weights names, init:PRESET or checkpoint paths")
    a = ap.parse_args()
    cfg = load_config(a.config)
    pairs = validation_pairs(data_split(cfg)[1], cfg)[1]
    for w in a.weights:
        e = closed_form_errors(model(w), pairs)
        print(f"{w}: mean {e.mean():.1f}°, median {np.median(e):.1f}°, < 5°: {np.mean(e < 5):.2f}, "
              f"< 15°: {np.mean(e < 15):.2f}, > 90°: {np.mean(e > 90):.2f} ({len(e)} pairs)")
        print("   ", np.round(np.sort(e)).astype(int).tolist())


if __name__ == "__main__":
    main()
