"""An experiment: a judge that sees every point's residual, not summaries of them — does it pick right poses of
partial pairs more often than the shipped judge (:mod:`equivreg.registration.judge`) and the fit?

    .venv/bin/python benchmarks/judge_points.py --train runs/judge,runs/judge2 --test runs/judge3 [--epochs 30]

Reads ``benchmarks/judge_collect.py``'s pose lists (and ``judge_fit.py``'s cached features beside them, for the
fit and the shipped judge). Per pose and per direction (the source moved onto the target, the target moved
back onto the source), each point's rotation-invariant residual: log distance to the other cloud's nearest
point and to its tangent plane (in target spacings), the normals' |cos|, whether it is matched (``MATCHED``),
and the matched share and mean log distance over its own cloud's ``GRAPH_NEIGHBOURS`` neighbours (whether
the unmatched points form one missing region or patches). A shared per-point network, mean- and max-pooled
per direction, then a small head: one score per pose (a PointNet over the residual field). Fitted
listwise (softmax over each pair's poses, the right ones the target: ``judge_fit``'s label) on ``SAMPLED``
poses a training pair — every right one, the best-fitting wrong ones and random others — and tested on
every pose of each held-out list. ``--with-summaries`` adds the shipped judge's inputs to the head.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
import torch

from equivreg.cloud import point_spacing
from equivreg.registration.judge import MATCHED, PairGeometry, point_residuals, shipped_judge
from judge_fit import first, load_split, share

#: Poses a training pair contributes: its right ones (at most half of these), then wrong ones, half of them
#: the best-fitting (the hard negatives), the rest drawn at random.
SAMPLED = 32
#: Points of each cloud the network sees (every ⌈N / POINTS⌉-th; the residuals are computed on all).
POINTS = 256
CHANNELS = 6


def point_features(g: PairGeometry, R: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``[K, n, CHANNELS]`` each way (source onto target, target back onto source) for poses ``[K, 3, 3]``, ``[K, 3]``."""
    return tuple(_channels(*way, g.graphs[1 - other]) for way, other in zip(point_residuals(g, R, t), (1, 0)))


def _channels(d: np.ndarray, plane: np.ndarray, cos: np.ndarray, graph: np.ndarray) -> np.ndarray:
    """One way's residuals ``[K, N]`` (:func:`~equivreg.registration.judge.point_residuals`) as the network's
    channels, on every ``⌈N / POINTS⌉``-th point (``graph``: each point's neighbours in its own cloud)."""
    logd = np.log1p(np.minimum(d, 50.0))
    matched = (d <= MATCHED).astype(np.float64)
    rows = np.s_[:: -(-d.shape[1] // POINTS)]
    return np.stack([logd, np.log1p(np.minimum(plane, 50.0)), cos, matched, matched[:, graph].mean(axis=2),
                     logd[:, graph].mean(axis=2)], axis=2)[:, rows].astype(np.float32)


def _pair(path: Path, keep: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    with np.load(path) as z:
        g = PairGeometry.of(z["source"], z["target"], z["source_normals"], z["target_normals"], point_spacing(z["target"]))
        R, t = z["rotations"], z["translations"]
        if keep is not None:
            R, t = R[keep], t[keep]
        return point_features(g, R, t)


def _padded(a: np.ndarray, n: int) -> np.ndarray:
    """Points padded to ``n`` by repeating the first (the pools are then unchanged)."""
    return a if a.shape[1] == n else np.concatenate([a, np.repeat(a[:, :1], n - a.shape[1], axis=1)], axis=1)


class PointJudge(torch.nn.Module):
    def __init__(self, summaries: int = 0, hidden: int = 64) -> None:
        super().__init__()
        self.point = torch.nn.ModuleList(torch.nn.Sequential(torch.nn.Linear(CHANNELS, hidden), torch.nn.ReLU(),
                                                             torch.nn.Linear(hidden, hidden), torch.nn.ReLU()) for _ in range(2))
        self.head = torch.nn.Sequential(torch.nn.Linear(4 * hidden + summaries, hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, 1))

    def forward(self, fwd: torch.Tensor, bwd: torch.Tensor, summaries: torch.Tensor | None = None) -> torch.Tensor:
        """``[..., n, CHANNELS]`` each way (and ``[..., S]``) -> ``[...]`` scores."""
        pooled = [torch.cat([h.mean(-2), h.amax(-2)], -1) for net, x in zip(self.point, (fwd, bwd)) for h in (net(x),)]
        z = torch.cat(pooled + ([] if summaries is None else [summaries]), -1)
        return self.head(z)[..., 0]


def _training_set(roots: list[Path], rng: np.random.Generator):
    fwd, bwd, right, summ = [], [], [], []
    for root in roots:
        split = load_split(root / "train")
        files = sorted((root / "train").glob("*.npz"))
        for p, path in enumerate(files):
            valid = np.flatnonzero(split.valid[p])
            ok = split.right[p, valid]
            if not ok.any():
                continue
            good = valid[ok][: SAMPLED // 2]
            bad = valid[~ok][np.argsort(split.fits[p, valid[~ok]])]
            hard = bad[: (SAMPLED - len(good)) // 2]
            rest = rng.choice(bad[len(hard):], min(len(bad) - len(hard), SAMPLED - len(good) - len(hard)), replace=False)
            keep = np.r_[good, hard, rest]
            if len(keep) < SAMPLED:
                continue
            f, b = _pair(path, keep)
            fwd.append(_padded(f, POINTS))
            bwd.append(_padded(b, POINTS))
            right.append(np.r_[np.ones(len(good), bool), np.zeros(SAMPLED - len(good), bool)])
            summ.append(split.inputs[p, keep])
    return (torch.from_numpy(np.stack(fwd)), torch.from_numpy(np.stack(bwd)), torch.from_numpy(np.stack(right)),
            torch.from_numpy(np.stack(summ)).float())


def _scores(net: PointJudge, root: Path, name: str, summaries: bool, scale: tuple[torch.Tensor, torch.Tensor]) -> np.ndarray:
    split = load_split(root / name)
    out = np.full(split.valid.shape, -np.inf)
    with torch.no_grad():
        for p, path in enumerate(sorted((root / name).glob("*.npz"))):
            f, b = _pair(path, None)
            n = int(split.valid[p].sum())
            s = torch.from_numpy(split.inputs[p, :n]).float()
            out[p, :n] = net(torch.from_numpy(f), torch.from_numpy(b), (s - scale[0]) / scale[1] if summaries else None).numpy()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--train", default="runs/judge,runs/judge2")
    ap.add_argument("--test", default="runs/judge3")
    ap.add_argument("--splits", default="test-partial,test-views,test-model")
    ap.add_argument("--epochs", type=int, default=30)
    ap.add_argument("--with-summaries", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    start = time.perf_counter()
    fwd, bwd, right, summ = _training_set([Path(r) for r in args.train.split(",")], rng)
    scale = (summ.mean((0, 1)), summ.std((0, 1)) + 1e-6)
    summ = (summ - scale[0]) / scale[1]
    print(f"{len(fwd)} training pairs of {SAMPLED} poses, features in {time.perf_counter() - start:.0f} s")
    order = torch.from_numpy(rng.permutation(len(fwd)))
    val, tr = order[: len(order) // 10], order[len(order) // 10:]
    net = PointJudge(summ.shape[-1] if args.with_summaries else 0)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-3, weight_decay=1e-4)
    best, state = -1.0, None
    for epoch in range(args.epochs):
        net.train()
        for batch in tr[torch.randperm(len(tr))].split(16):
            s = net(fwd[batch], bwd[batch], summ[batch] if args.with_summaries else None)
            loss = (torch.logsumexp(s, 1) - torch.logsumexp(s.masked_fill(~right[batch], -1e9), 1)).mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
        with torch.no_grad():
            s = net(fwd[val], bwd[val], summ[val] if args.with_summaries else None)
            r = float(right[val, s.argmax(1)].float().mean())
        if r > best:
            best, state = r, {k: v.clone() for k, v in net.state_dict().items()}
        print(f"epoch {epoch}: loss {float(loss.detach()):.3f}, validation right first {r:.3f} ({time.perf_counter() - start:.0f} s)", flush=True)
    net.load_state_dict(state)
    net.eval()
    judge = shipped_judge()
    print("\n| split | pairs | any right pose | verify's fit | shipped judge | point judge |\n|---|---|---|---|---|---|")
    for name in args.splits.split(","):
        split = load_split(Path(args.test) / name)
        shipped = np.stack([np.where(v, judge.network(x), -np.inf) for x, v in zip(split.inputs, split.valid)])
        ours = _scores(net, Path(args.test), name, args.with_summaries, scale)
        cells = [f"{share(first(s, split.valid), split.right):.3f} / {share(first(s, split.valid), split.errors < 5.0):.3f}"
                 for s in (-split.fits, shipped, ours)]
        print(f"| {name} | {len(split.valid)} | {np.mean(split.right.any(1)):.3f} | " + " | ".join(cells) + " |")
    print("\n(each cell: right first / within 5°)")


if __name__ == "__main__":
    main()
