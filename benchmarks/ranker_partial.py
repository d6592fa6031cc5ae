"""Can a learned mix of fit criteria judge partial poses where each criterion alone cannot?

    .venv/bin/python benchmarks/ranker_partial.py --descriptors CKPT [--train 240] [--limit 40]

Training pairs: ``--train`` ModelNet10 training shapes (``data/mn10vox``, surfaces of ``equivreg prepare``),
each an RPM-Net partial pair at 180° (:func:`~equivreg.data.perturb.partial_pair`, seeded); held out: the
modelnet-partial ``--asymmetric`` pairs at 180° (seed 0). Per pair every pose of
``replay_partial.pair_poses`` (frames, search rotations, FPFH and the learned descriptors' RANSAC poses,
all polished, none pruned) and its criteria (``replay_partial.CRITERIA`` and the descriptors'
agreement), taken relative to the pair's best (log ratio of the distances, difference of the shares).
A linear score is fitted by a listwise softmax loss (the poses within 5° of the truth as the target,
L2 weight ``λ``); printed: recall@5° of each criterion's first pose and of the fitted score's, train and
held out, beside the share of pairs with any pose within 5° (the ceiling of any judge).
"""

from __future__ import annotations

import argparse
import glob
import os
import types
import warnings

import numpy as np
import torch

from replay_partial import CRITERIA, agreement, pair_poses

from equivreg.data.perturb import partial_pair
from equivreg.evaluate.benchmark import _shift, make_cases
from equivreg.registration import RegistrationOptions
from equivreg.registration.pipeline import prepared_model

NAMES = [*CRITERIA, "descriptors' agreement"]
DISTANCES = 5  # the first five criteria are distances (lower is better, > 0); the rest shares (negated)
RIGHT_DEG = 5.0


def criteria(case, describe) -> tuple[np.ndarray, np.ndarray]:
    """Per pose ``[K, len(NAMES)]`` relative to the pair's best, and the poses' errors ``[K]``."""
    _, err, ds, _ = pair_poses(case, describe)
    desc = describe(case.pair.source, case.pair.target)
    x = np.array([[f(d) for f in CRITERIA.values()] + [agreement(d, desc)] for d in ds])
    logs = np.log(np.maximum(x[:, :DISTANCES], 1e-12))
    return np.c_[logs - logs.min(0), x[:, DISTANCES:] - x[:, DISTANCES:].min(0)], err


def training_cases(count: int, root: str, rng: np.random.Generator) -> list:
    """``count`` RPM-Net partial pairs at 180° of distinct ModelNet10 training surfaces under ``root``."""
    dirs = sorted(glob.glob(os.path.join(root, "*_train_*")))
    cases = []
    for k in rng.choice(len(dirs), count, replace=False):
        surface = np.load(os.path.join(dirs[k], "pointcloud.npz"))["points"].astype(np.float64)
        cases.append(types.SimpleNamespace(pair=_shift(partial_pair(surface, rng, 180.0), rng)))
    return cases


def recall(pairs: list[tuple[np.ndarray, np.ndarray]], w: np.ndarray) -> float:
    return float(np.mean([err[np.argmin(x @ w)] < RIGHT_DEG for x, err in pairs]))


def fit(pairs: list[tuple[np.ndarray, np.ndarray]], lam: float) -> np.ndarray:
    """The listwise softmax fit of a linear score (lower is better), started from verify's criterion."""
    groups = [(torch.from_numpy(x), torch.from_numpy(err < RIGHT_DEG)) for x, err in pairs if (err < RIGHT_DEG).any()]
    w = torch.zeros(len(NAMES), dtype=torch.float64)
    w[0] = 1.0
    w.requires_grad_(True)
    opt = torch.optim.LBFGS([w], max_iter=200)

    def closure() -> torch.Tensor:
        opt.zero_grad()
        loss = sum(torch.logsumexp(-(x @ w), 0) - torch.logsumexp(-(x[right] @ w), 0) for x, right in groups)
        loss = loss / len(groups) + lam * (w**2).sum()
        loss.backward()
        return loss

    opt.step(closure)
    return w.detach().numpy()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--descriptors", required=True, help="weights with learned descriptors (a checkpoint)")
    ap.add_argument("--train", type=int, default=240)
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--data", default="data/mn10vox")
    ap.add_argument("--seed", type=int, default=123)
    a = ap.parse_args()
    warnings.simplefilter("ignore")
    describe = prepared_model(a.descriptors, RegistrationOptions(descriptors="learned"))[2]
    train = [criteria(c, describe) for c in training_cases(a.train, a.data, np.random.default_rng(a.seed))]
    test = [criteria(c, describe) for c in make_cases("modelnet-partial", (180.0,), limit=a.limit, seed=0, asymmetric=True)[0]]
    ceiling = [np.mean([(err < RIGHT_DEG).any() for _, err in p]) for p in (train, test)]
    print(f"{len(train)} training pairs, {len(test)} held out; any pose within {RIGHT_DEG:g}°: {ceiling[0]:.3f} / {ceiling[1]:.3f}")
    print(f"\n| score | recall@{RIGHT_DEG:g}° train | held out |\n|---|---|---|")
    for i, name in enumerate(NAMES):
        print(f"| {name} | {recall(train, np.eye(len(NAMES))[i]):.3f} | {recall(test, np.eye(len(NAMES))[i]):.3f} |")
    for lam in (1e-3, 1e-2, 1e-1):
        w = fit(train, lam)
        print(f"| fitted, λ = {lam:g}: {np.array2string(w, precision=2)} | {recall(train, w):.3f} | {recall(test, w):.3f} |")


if __name__ == "__main__":
    main()
