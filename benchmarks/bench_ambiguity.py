"""How much of ``register``'s mean error is symmetry: flagged, and geometrically undecidable.

    .venv/bin/python benchmarks/bench_ambiguity.py [--dataset modelnet40] [--limit 30] [--json OUT]

For the modelnet suites' pairs at the maximum angle 180° (the benchmark's own: its angles and seed), with
the shipped default weights and ``register``'s defaults, it reports per suite:

* the mean and median rotation error, and the pairs off by more than 10°;
* ``flagged``: results with ``ambiguous`` set (another pose fits nearly as well, see
  :data:`equivreg.registration.defaults.AMBIGUOUS_RATIO`), how many of the > 10° errors they catch, and the
  mean error of the results that are not flagged — what a caller who rejects flagged results gets;
* ``undecidable``: > 10° errors where ``verify`` itself, given the returned pose and the true one
  (both polished again from there, its own scores and tie rule), still keeps the returned pose: the
  choice by fit cannot tell them apart — nor can an equivariant method for an exactly symmetric
  shape. Their share of the mean is a floor that better weights do not remove (the choice, not the
  hypotheses, fails there); "mean without them" counts them as 0°.
"""

from __future__ import annotations

import argparse
import json
import warnings

import numpy as np

from equivreg.cloud import farthest_point_sample
from equivreg.evaluate.benchmark import ANGLES, make_cases
from equivreg.evaluate.metrics import rotation_errors
from equivreg.registration import defaults, register_many, verify


POINTS = defaults.POINTS  # register's default


def _verified_on(points: np.ndarray) -> np.ndarray:
    """The points ``register`` verifies a cloud on (its default FPS, up to ``POINTS`` per cloud)."""
    return farthest_point_sample(points, POINTS) if len(points) > POINTS else points


def run(suite: str, dataset: str, limit: int | None) -> dict:
    cases, label = make_cases(suite, ANGLES, limit=limit, dataset=dataset)  # the page's pairs (one generator for all angles)
    cases = [c for c in cases if c.max_angle == 180.0]
    results = register_many([(c.pair.source, c.pair.target) for c in cases], points=POINTS)
    err = np.array([float(rotation_errors(r.rotation[None], c.pair.rotation[None])[0]) for r, c in zip(results, cases)])
    flagged = np.array([r.ambiguous for r in results])
    undecidable = np.zeros(len(cases), dtype=bool)
    for i, (res, case) in enumerate(zip(results, cases)):
        if err[i] <= 10.0:
            continue
        src, tgt = _verified_on(case.pair.source), _verified_on(case.pair.target)
        undecidable[i] = verify(src, tgt, np.stack([res.rotation, case.pair.rotation])).best == 0
    wrong = err > 10.0
    return {
        "suite": suite, "dataset": label, "pairs": len(cases), "mean_deg": float(err.mean()), "median_deg": float(np.median(err)),
        "wrong": int(wrong.sum()), "flagged": int(flagged.sum()), "wrong_flagged": int((wrong & flagged).sum()),
        "mean_unflagged_deg": float(err[~flagged].mean()) if (~flagged).any() else float("nan"),
        "undecidable": int(undecidable.sum()), "undecidable_share_of_mean_deg": float(err[undecidable].sum() / len(cases)),
        "mean_without_undecidable_deg": float(np.where(undecidable, 0.0, err).mean()),
        "undecidable_classes": sorted({c.category for c, u in zip(cases, undecidable) if u}),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--dataset", default="modelnet40", choices=("modelnet40", "modelnet10"))
    ap.add_argument("--limit", type=int, default=30, help="shapes per suite, evenly spread (0: all)")
    ap.add_argument("--json", metavar="OUT")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    rows = [run(s, args.dataset, args.limit or None) for s in ("modelnet-noise", "modelnet-density", "modelnet-resample")]
    print(f"{rows[0]['dataset']}; max angle 180°; register's defaults, shipped default weights\n")
    print("| suite | mean° | median° | > 10° | flagged (of them > 10°) | mean° unflagged | undecidable > 10° | their share of the mean° | mean° with them at 0 | undecidable classes |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['suite']} | {r['mean_deg']:.2f} | {r['median_deg']:.2f} | {r['wrong']}/{r['pairs']} | {r['flagged']} ({r['wrong_flagged']}) | "
              f"{r['mean_unflagged_deg']:.2f} | {r['undecidable']} | {r['undecidable_share_of_mean_deg']:.2f} | "
              f"{r['mean_without_undecidable_deg']:.2f} | {', '.join(r['undecidable_classes'])} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
