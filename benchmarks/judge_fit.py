"""Fit the learned judge of fit on collected poses, and measure it against the fit score on held-out pairs.

    .venv/bin/python benchmarks/judge_fit.py --data runs/judge [--out src/equivreg/weights/judge.npz] [--hidden 64] [--epochs 400]

Reads ``benchmarks/judge_collect.py``'s pairs; computes each pose's
:func:`~equivreg.registration.judge.pose_features` (cached beside them as ``features-<split>.npz``);
fits :class:`~equivreg.registration.judge.Judge` by a listwise softmax loss (the poses within
``RIGHT_DEG`` of the truth as the target) on the training pairs, ``--validation`` of them held back to
choose the epoch; prints recall@5° of the pose ranked first by verify's fit (point-to-plane, trimmed
both ways) and by the judge on every split, beside the share with any pose within 5° (the ceiling).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch

from equivreg.cloud import point_spacing
from equivreg.registration.judge import FEATURES, Judge, PairGeometry, judge_inputs, pose_features
from equivreg.registration.scoring import alignment_score

RIGHT_DEG = 5.0


def load_split(folder: Path) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Judge inputs ``[P, K, 2F]``, errors ``[P, K]``, verify's fit ``[P, K]`` and which poses exist
    ``[P, K]`` (pairs with fewer poses are padded) of a split (cached beside it, for today's ``FEATURES``)."""
    cache = folder.parent / f"features-{folder.name}.npz"
    if cache.exists():
        with np.load(cache) as z:
            if "names" in z.files and tuple(z["names"]) == FEATURES:
                return z["inputs"], z["errors"], z["fits"], z["valid"]
    rows = []
    for path in sorted(folder.glob("*.npz")):
        with np.load(path) as z:
            g = PairGeometry.of(z["source"], z["target"], z["source_normals"], z["target_normals"], point_spacing(z["target"]))
            fits = [alignment_score(g.source, g.target, R, t, trees=g.trees, normals=(g.source_normals, g.target_normals))
                    for R, t in zip(z["rotations"], z["translations"])]
            x = judge_inputs(pose_features(g, z["rotations"], z["translations"]))
            rows.append((x[None], z["errors"][None], np.asarray(fits)[None], np.ones((1, len(x)), dtype=bool)))
    out = _joined(rows)
    np.savez(cache, inputs=out[0], errors=out[1], fits=out[2], valid=out[3], names=np.array(FEATURES))
    return out


def _joined(parts: list[tuple[np.ndarray, ...]]) -> tuple[np.ndarray, ...]:
    """Inputs, errors, fits and validity of several pairs or splits joined along pairs, padded to the
    most poses (padded poses: inputs 0, errors and fits inf, not valid)."""
    k = max(p[0].shape[1] for p in parts)
    fill = (0.0, np.inf, np.inf, False)
    return tuple(np.concatenate([np.pad(p[i], [(0, 0), (0, k - p[i].shape[1])] + [(0, 0)] * (p[i].ndim - 2), constant_values=fill[i])
                                 for p in parts]) for i in range(4))


def recall(scores: np.ndarray, errors: np.ndarray) -> float:
    """Share of pairs whose highest-scored pose is within RIGHT_DEG (padded poses: error inf)."""
    return float(np.mean(errors[np.arange(len(errors)), np.where(np.isfinite(errors), scores, -np.inf).argmax(1)] < RIGHT_DEG))


def fit(x: np.ndarray, right: np.ndarray, valid: np.ndarray, val: tuple[np.ndarray, np.ndarray], hidden: int, epochs: int,
        seed: int, decay: float) -> Judge:
    """The listwise fit of a two-hidden-layer ReLU network on pairs ``x`` ``[P, K, 2F]``, ``right`` ``[P, K]``
    (``valid``: the poses that exist)."""
    torch.manual_seed(seed)
    mean, scale = x[valid].mean(0), x[valid].std(0) + 1e-6
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[-1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden),
                              torch.nn.ReLU(), torch.nn.Linear(hidden, 1))
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=decay)
    keep = right.any(1)
    xt = torch.from_numpy((x[keep] - mean) / scale).float()
    rt, vt = torch.from_numpy(right[keep]), torch.from_numpy(valid[keep])
    xv = torch.from_numpy((val[0] - mean) / scale).float()
    best, state = -1.0, None
    for epoch in range(epochs):
        s = net(xt)[..., 0]
        loss = (torch.logsumexp(s.masked_fill(~vt, -1e9), 1) - torch.logsumexp(s.masked_fill(~rt, -1e9), 1)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if epoch % 10 == 9:
            with torch.no_grad():
                r = recall(net(xv)[..., 0].numpy(), val[1])
            if r > best:
                best, state = r, [p.detach().clone() for p in net.parameters()]
    ws = [p.detach().numpy().astype(np.float64) for p in (state or list(net.parameters()))]
    layers = tuple((ws[i].T.copy(), ws[i + 1]) for i in range(0, len(ws), 2))
    print(f"validation recall@{RIGHT_DEG:g}° of the chosen epoch: {best:.3f}")
    return Judge(layers, mean.astype(np.float64), scale.astype(np.float64))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", default="runs/judge", help="collected folders, comma-separated (held-out splits: the first's)")
    ap.add_argument("--out", help="where to save the judge (.npz)")
    ap.add_argument("--hidden", type=int, default=64)
    ap.add_argument("--epochs", type=int, default=400)
    ap.add_argument("--decay", type=float, default=1e-3, help="AdamW's weight decay")
    ap.add_argument("--validation", type=float, default=0.15)
    ap.add_argument("--seed", type=int, default=0)
    a = ap.parse_args()
    roots = [Path(r) for r in a.data.split(",")]
    splits = {p.name: load_split(p) for p in sorted(roots[0].iterdir()) if p.is_dir()}
    splits["train"] = _joined([splits["train"]] + [load_split(r / "train") for r in roots[1:]])
    x, e, _, ok = splits["train"]
    order = np.random.default_rng(a.seed).permutation(len(x))
    nv = int(a.validation * len(x))
    v, t = order[:nv], order[nv:]
    judge = fit(x[t], e[t] < RIGHT_DEG, ok[t], (x[v], e[v]), a.hidden, a.epochs, a.seed, a.decay)
    print(f"{len(FEATURES)} features; {len(t)} training pairs, {nv} for validation\n")
    print(f"| split | pairs | any pose ≤ {RIGHT_DEG:g}° | verify's fit: recall@{RIGHT_DEG:g}° | judge |\n|---|---|---|---|---|")
    for name, (xs, es, fits, _) in splits.items():
        rows = t if name == "train" else slice(None)
        judged = np.stack([judge.network(p) for p in xs[rows]])
        print(f"| {name} | {len(es[rows])} | {np.mean(es[rows].min(1) < RIGHT_DEG):.3f} | {recall(-fits[rows], es[rows]):.3f} | {recall(judged, es[rows]):.3f} |")
    if a.out:
        judge.save(a.out, recipe=f"benchmarks/judge_fit.py --data {a.data} --hidden {a.hidden} --epochs {a.epochs} --decay {a.decay} --seed {a.seed}")
        print(f"saved {a.out}")


if __name__ == "__main__":
    main()
