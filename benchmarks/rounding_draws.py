"""A suite's scores over rounding-level draws of its inputs: how much of a difference is chance.

    .venv/bin/python benchmarks/rounding_draws.py [--suite 3dmatch-whole] [--methods equivreg] [--limit 40] [--draws 0,1,2,3]

Draw 0 is the suite as ``equivreg benchmark`` builds it; draw ``k > 0`` adds Gaussian noise of
``1e-12`` of each target's extent to it (seeded by ``k``), far below any sensor's resolution. Whole
3DMatch fragments turned out chaotic in such bits (docs/benchmarks.md, "Rounding alone moves these
numbers"): compare methods or commits by the spread over draws, not by one run. Prints, per method and
draw, the mean rotation error and — on the 3DMatch suites — the registration recall, then their means.
"""

from __future__ import annotations

import argparse
import warnings

import numpy as np

import equivreg.evaluate.benchmark as benchmark

#: The perturbation of a draw, relative to a target's largest coordinate: rounding-level.
JITTER = 1e-12


def jittered(draw: int):  # noqa: ANN201
    """``make_cases`` with the targets perturbed by draw ``draw`` (0: unchanged)."""
    real = benchmark.make_cases

    def make(*args, **kwargs):  # noqa: ANN002, ANN003, ANN202
        cases, label = real(*args, **kwargs)
        rng = np.random.default_rng(draw)
        for case in cases if draw else ():
            target = case.pair.target
            target += rng.normal(scale=JITTER, size=target.shape) * np.abs(target).max()
        return cases, label

    return make


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--suite", default="3dmatch-whole")
    ap.add_argument("--methods", default="equivreg")
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--angle", type=float, default=180.0)
    ap.add_argument("--draws", default="0,1,2,3", help="comma-separated draw numbers (0: the suite unperturbed)")
    args = ap.parse_args()
    warnings.simplefilter("ignore")
    real, scores = benchmark.make_cases, {}
    try:
        for draw in (int(d) for d in args.draws.split(",")):
            benchmark.make_cases = jittered(draw)
            out = benchmark.run_suite(args.suite, methods=tuple(args.methods.split(",")), angles=(args.angle,), limit=args.limit,
                                      progress=False)
            for row in out["results"]:
                rr = row.get("registration_recall")
                scores.setdefault(row["method"], []).append((row["mean_deg"], rr))
                print(f"draw {draw} {row['method']}: mean {row['mean_deg']:.2f}°" + ("" if rr is None else f", registration recall {rr:.3f}"),
                      flush=True)
    finally:
        benchmark.make_cases = real
    for method, rows in scores.items():
        mean = np.mean([r[0] for r in rows])
        recalls = [r[1] for r in rows if r[1] is not None]
        extra = f", registration recall {np.mean(recalls):.3f} ({min(recalls):.3f}–{max(recalls):.3f})" if recalls else ""
        print(f"{method} over {len(rows)} draws: mean {mean:.2f}°{extra}")


if __name__ == "__main__":
    main()
