"""How good are a model's learned descriptors at matching, against FPFH, on the same pairs.

    .venv/bin/python benchmarks/descriptor_matches.py --weights W[,W2...] [--suite modelnet-partial] [--limit 40] [--seed 0]

Per pair (at 180°, ``make_cases`` with ``--seed``; the page uses seed 0), both clouds as given: the
matches of each descriptor (every point's nearest descriptor in the other cloud, both ways), the
fraction of them the truth puts within 2 target point spacings of each other (inlier ratio), and the
RANSAC poses of ``descriptor_poses`` (seed 0): recall@5° / @10° of the best supported one and how many
pairs have any of them within 10° (what the polish can start from). FPFH as ``register`` matches it on
clouds of this size; learned descriptors as ``register`` computes them (``learned_describer``).
Trained weights against ``init:PRESET`` (untrained) on the same pairs tells what the training bought.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np
import torch

from equivreg.cloud import point_spacing
from equivreg.evaluate.benchmark import make_cases
from equivreg.geometry import rotation_error_deg
from equivreg.models import UntrainedModelWarning
from equivreg.registration import RegistrationOptions
from equivreg.registration.correspondence import descriptor_matches
from equivreg.registration.pipeline import prepared_model


def scores(cases, describe) -> dict[str, float]:
    inliers, top, anyof = [], [], []
    for case in cases:
        p = case.pair
        m = descriptor_matches(p.source, p.target, describe=describe)
        moved = (m.source.numpy() + m.source_centre) @ p.rotation.T + p.translation
        inliers.append(float((np.linalg.norm(moved - (m.target.numpy() + m.target_centre), axis=1) < 2 * point_spacing(p.target)).mean()))
        T = m.poses()
        err = rotation_error_deg(torch.from_numpy(T[:, :3, :3]), torch.from_numpy(p.rotation).expand(len(T), 3, 3)).numpy() if len(T) else np.full(1, 180.0)
        top.append(err[0])
        anyof.append(err.min())
    top, anyof = np.array(top), np.array(anyof)
    return {"inlier ratio": float(np.mean(inliers)), "top recall@5": float((top < 5).mean()), "top recall@10": float((top < 10).mean()),
            "any within 10": float((anyof < 10).mean())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", required=True, help="comma-separated weights with learned descriptors (e.g. a checkpoint, init:tiny)")
    ap.add_argument("--suite", default="modelnet-partial")
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    cases, label = make_cases(a.suite, (180.0,), limit=a.limit, seed=a.seed)
    print(f"{a.suite} at 180°, {len(cases)} pairs ({label}), seed {a.seed}")
    rows = {"fpfh": scores(cases, None)}
    for w in a.weights.split(","):
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", UntrainedModelWarning)
            rows[w] = scores(cases, prepared_model(w, RegistrationOptions(descriptors="learned"))[2])
    keys = list(rows["fpfh"])
    print("| descriptors | " + " | ".join(keys) + " |\n|---|" + "---|" * len(keys))
    for name, r in rows.items():
        print(f"| {name} | " + " | ".join(f"{r[k]:.3f}" for k in keys) + " |")


if __name__ == "__main__":
    main()
