"""A refactor's guard: register fixed pairs in every --align/--refine mode and save, or compare, the answers.

    python benchmarks/snapshot_registration.py --out /tmp/before.npz      # before the change
    python benchmarks/snapshot_registration.py --compare /tmp/before.npz  # after: exit 1 on any difference

Pairs: the benchmark's own (ModelNet40 subset noise / densities / resampling at 180°, and 3DMatch
fragment pairs, which take the widened search path), so every stage of ``register`` is exercised.
"""

from __future__ import annotations

import argparse
import sys
import warnings

import numpy as np

from equivreg import register_many
from equivreg.evaluate.benchmark import make_cases

#: (align, refine) modes compared; 3DMatch pairs skip ICP (seconds per pair).
MODES = (("verify", "fast"), ("verify", "icp"), ("verify", "none"), ("features", "none"), ("axes", "fast"), ("search", "fast"))
SUITES = (("modelnet-noise", 6), ("modelnet-density", 6), ("modelnet-resample", 6), ("3dmatch", 3))


def _fit(result) -> float:  # noqa: ANN001
    """The kept pose's fit score (diagnostics were a dict before equivreg.registration became a package)."""
    diag = result.diagnostics
    return float(diag["fit"] if isinstance(diag, dict) else diag.fit)


def snapshot() -> dict[str, np.ndarray]:
    """Every mode's rotations, translations and fits on every suite's pairs."""
    out: dict[str, np.ndarray] = {}
    for suite, limit in SUITES:
        cases, _ = make_cases(suite, (180.0,), limit=limit)
        pairs = [(c.pair.source, c.pair.target) for c in cases]
        for align, refine in MODES:
            if suite == "3dmatch" and refine == "icp":
                continue
            with warnings.catch_warnings():
                warnings.simplefilter("ignore")
                results = register_many(pairs, align=align, refine=refine)
            key = f"{suite}/{align}/{refine}"
            out[key + "/rotation"] = np.stack([r.rotation for r in results])
            out[key + "/translation"] = np.stack([r.translation for r in results])
            out[key + "/fit"] = np.array([_fit(r) for r in results])
            print(f"{key}: {len(results)} pairs", file=sys.stderr, flush=True)
    return out


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument("--out", help="write the snapshot (.npz)")
    group.add_argument("--compare", help="compare with a snapshot written before")
    parser.add_argument("--atol", type=float, default=1e-9, help="largest difference that counts as equal (default 1e-9)")
    args = parser.parse_args()
    now = snapshot()
    if args.out:
        np.savez(args.out, **now)
        return 0
    before = dict(np.load(args.compare))
    worst = 0.0
    for key in sorted(set(before) | set(now)):
        if key not in before or key not in now:
            print(f"{key}: only in {'the snapshot' if key in before else 'this run'}")
            worst = np.inf
            continue
        diff = float(np.abs(before[key] - now[key]).max())
        worst = max(worst, diff)
        if diff > args.atol:
            print(f"{key}: differs by up to {diff:.3g}")
    print(f"largest difference {worst:.3g} over {len(now)} arrays")
    return 0 if worst <= args.atol else 1


if __name__ == "__main__":
    sys.exit(main())
