"""Time and peak memory of one registration against cloud size, equivreg beside FPFH-RANSAC.

    .venv/bin/python benchmarks/bench_scale.py [--sizes 10000,100000,1000000] [--methods equivreg,fpfh-ransac]
                                               [--repeats 3] [--baseline-max 1000000] [--json OUT]

Each pair: two independent samples of ``--sizes`` points of one embedded procedural shape (the
``box-stack`` family: no data needed), the target turned by a random rotation of up to 180° and
shifted. Every (method, size) runs ``--repeats`` times, each in a fresh process, so that its peak
resident memory (``ru_maxrss``, Linux: KiB) is its own; the table gives the median seconds of the registration
alone (sampling the shape excluded), the largest peak, the process' memory before registering
(Python, torch, the clouds) and the median rotation error. Methods other than equivreg run only up to
``--baseline-max`` points (larger sizes print ``skipped``): FPFH-RANSAC on every point took ~50 s at
100k; it now matches on ≤ 4096 farthest-point samples, as ``register`` does (1.2 s at 1M).
"""

from __future__ import annotations

import argparse
import json
import resource
import subprocess
import sys
import time
import warnings

import numpy as np


def _pair(n: int, seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Source, target and the true rotation and translation (target = source @ R.T + t, resampled)."""
    import torch

    from equivreg.data.shapes import procedural_shape
    from equivreg.geometry import random_rotation

    shape = procedural_shape("box-stack", seed)
    rng = np.random.default_rng(seed)
    src, tgt = shape.surface(n, rng)[0], shape.surface(n, rng)[0]
    R = random_rotation(1, 180.0, generator=torch.Generator().manual_seed(seed))[0].numpy()
    t = rng.normal(size=3)
    return src, tgt @ R.T + t, R, t


def _one(method: str, n: int) -> dict[str, float]:
    """One registration in this process: seconds, peak and starting memory (MB), rotation error (°)."""
    from equivreg.evaluate.methods import METHODS, run_method
    from equivreg.geometry import rotation_error_deg
    import torch

    import open3d  # noqa: F401 — imported once per process (~1.2 s here), as loading the weights: not the registration's time

    src, tgt, R, _ = _pair(n)
    warnings.simplefilter("ignore")
    if method not in METHODS:
        raise SystemExit(f"unknown method {method!r}: choose from {', '.join(METHODS)}")
    if method.startswith("equivreg"):
        from equivreg import register
        from equivreg.models import load_model

        model = load_model(None)  # loading the weights is not the registration's time
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        start = time.perf_counter()
        T = register(src, tgt, model=model, refine="icp" if method == "equivreg+icp" else "fast").transformation
    else:
        base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024
        start = time.perf_counter()
        T = run_method(method, [(src, tgt)], {"seed": 0})[0].transforms[0]
    seconds = time.perf_counter() - start
    err = float(rotation_error_deg(torch.from_numpy(T[None, :3, :3]), torch.from_numpy(R[None]))[0])
    return {"seconds": seconds, "peak_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, "base_mb": base,
            "rotation_error_deg": err}


def _child(method: str, n: int) -> dict[str, float]:
    """One measurement in a fresh process (its stderr shown if it fails)."""
    done = subprocess.run([sys.executable, __file__, "--one", method, str(n)], capture_output=True, text=True)
    if done.returncode:
        raise SystemExit(f"{method} at {n} points failed:\n{done.stderr}")
    return json.loads(done.stdout.splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--sizes", default="10000,100000,1000000")
    parser.add_argument("--methods", default="equivreg,fpfh-ransac")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--baseline-max", type=int, default=1_000_000)
    parser.add_argument("--json")
    parser.add_argument("--one", nargs=2, metavar=("METHOD", "SIZE"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.one:
        print(json.dumps(_one(args.one[0], int(args.one[1]))))
        return
    rows = []
    print(f"{'method':<14} {'points':>9} {'seconds':>8} {'peak MB':>8} {'start MB':>8} {'error':>7}")
    for n in (int(s) for s in args.sizes.split(",")):
        for method in args.methods.split(","):
            if not method.startswith("equivreg") and n > args.baseline_max:
                print(f"{method:<14} {n:>9}  skipped (over --baseline-max {args.baseline_max})", flush=True)
                continue
            runs = [_child(method, n) for _ in range(args.repeats)]
            row = {"method": method, "points": n, "seconds": float(np.median([r["seconds"] for r in runs])),
                   "peak_mb": max(r["peak_mb"] for r in runs), "base_mb": float(np.median([r["base_mb"] for r in runs])),
                   "rotation_error_deg": float(np.median([r["rotation_error_deg"] for r in runs])), "repeats": args.repeats}
            rows.append(row)
            print(f"{method:<14} {n:>9} {row['seconds']:>8.2f} {row['peak_mb']:>8.0f} {row['base_mb']:>8.0f} "
                  f"{row['rotation_error_deg']:>6.2f}°", flush=True)
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)


if __name__ == "__main__":
    main()
