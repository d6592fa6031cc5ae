"""How far two clouds' features are from rotating into each other, layer by layer.

    .venv/bin/python benchmarks/feature_consistency.py [--weights tiny,init:tiny-kernel] [--suite modelnet-resample] [--limit 30]

Per pair of a suite at 180° (``make_cases``, seed 0): each cloud normalised as ``register`` does, then
the encoder's features after the edge layer and after every residual block (mean over points), and
the output ``Q``, compared as ``‖F_t − F_s Rᵀ‖ / ‖F_s‖`` under the true rotation ``R`` (0 for rotated
copies; the closed form needs it small against ``Q``'s conditioning). Prints the median over pairs per
stage, and the median singular-value ratios ``s2/s1``, ``s3/s1`` of ``Q`` beside the cloud's own
second moments' (what the principal axes rest on).
"""

from __future__ import annotations

import argparse

import numpy as np
import torch

from equivreg.cloud import normalize_cloud
from equivreg.evaluate.benchmark import make_cases
from equivreg.models import load_model


def stages(encoder: torch.nn.Module, x: np.ndarray) -> list[np.ndarray]:
    """The features ``[C, 3]`` of a normalised cloud ``x`` after the edge layer, each block (mean over
    points) and the output ``Q`` (the encoder's forward, step by step)."""
    edge = encoder.edge(torch.from_numpy(x)[None])
    net = encoder.blocks[0](edge)
    out = [edge.mean(-1), net.mean(-1)]
    for pool, block in zip(encoder.pools, encoder.blocks[1:]):
        net = block(net, pooled=pool(net, keepdim=True))
        out.append(net.mean(-1))
    out.append(encoder.fc_c(encoder.actvn(encoder.pools[-1](net))))
    return [o[0].numpy() for o in out]


def ratios(m: np.ndarray) -> tuple[float, float]:
    s = np.linalg.svd(m, compute_uv=False)
    return s[1] / s[0], s[2] / s[0]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--weights", default="tiny,init:tiny-kernel", help="comma-separated weights names or paths")
    ap.add_argument("--suite", default="modelnet-resample")
    ap.add_argument("--limit", type=int, default=30)
    args = ap.parse_args()
    cases, label = make_cases(args.suite, (180.0,), limit=args.limit, seed=0)
    print(f"{label}; median over {len(cases)} pairs at 180°: ‖F_t − F_s Rᵀ‖ / ‖F_s‖ after the edge layer, blocks 1.., the output Q")
    for name in args.weights.split(","):
        encoder = load_model(name).double().eval().encoder
        diffs, q_ratios, cloud_ratios = [], [], []
        with torch.no_grad():
            for case in cases:
                source, target = normalize_cloud(case.pair.source)[0], normalize_cloud(case.pair.target)[0]
                a, b = stages(encoder, source), stages(encoder, target)
                diffs.append([np.linalg.norm(x @ case.pair.rotation.T - y) / np.linalg.norm(x) for x, y in zip(a, b)])
                q_ratios.append(ratios(a[-1]))
                cloud_ratios.append(tuple(np.sqrt(r) for r in ratios(source.T @ source)))
        d = np.median(np.array(diffs), axis=0)
        q, c = np.median(np.array(q_ratios), axis=0), np.median(np.array(cloud_ratios), axis=0)
        print(f"{name}: " + " ".join(f"{v:.3f}" for v in d) + f" | Q s2/s1 {q[0]:.2f} s3/s1 {q[1]:.2f}"
              f" | cloud (RMS extents) {c[0]:.2f} {c[1]:.2f}")


if __name__ == "__main__":
    main()
