"""Fit the learned judge of fit on collected poses, and measure it against the fit score on held-out pairs.

    .venv/bin/python benchmarks/judge_fit.py --data runs/judge [--out src/equivreg/weights/judge.npz] [--hidden 64] [--epochs 400]

Reads ``benchmarks/judge_collect.py``'s pairs; computes each pose's
:func:`~equivreg.registration.judge.pose_features` (cached beside them as ``features-<split>.npz``);
fits :class:`~equivreg.registration.judge.Judge` by a listwise softmax loss (the right poses as the
target: within ``RIGHT_DEG`` of the true rotation *and* the source's points within ``RIGHT_SLIDE``
spacings of where the true pose puts them, RMS — a pose with the right rotation slid along a plane is
wrong) on the training pairs, ``--validation`` of them held back to choose the epoch; prints, on every
split, the share of pairs whose pose ranked first by verify's fit (point-to-plane, trimmed both ways)
and by the judge is right, and within 5° (rotation only, the object suites' recall@5°), beside the
share with any right pose (the ceiling); on scene splits also the share within 0.2 m RMS (the field's
registration recall).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import NamedTuple

import numpy as np
import torch

from equivreg.cloud import point_spacing
from equivreg.evaluate.benchmark import WRONG_OBJECT_DEG, WRONG_SCAN_DEG, WRONG_SCAN_M
from equivreg.geometry import rotation_error_deg
from equivreg.registration import defaults
from equivreg.registration.judge import FEATURES, Judge, PairGeometry, judge_inputs, pose_features
from equivreg.registration.scoring import alignment_score

RIGHT_DEG = 5.0
#: A right pose's RMS displacement of the source's points from the true pose's, in target spacings: at
#: 1024 points 0.1 of a unit object's radius (the rotation's 5° moves them 0.05–0.09), 0.1 m on a 7-Scenes frame.
RIGHT_SLIDE = 3.0
#: The field's registration recall: RMS displacement below this many metres (scene splits).
SCENE_RMSE = 0.2


class Split(NamedTuple):
    """A split's pose lists, pairs padded to the most poses: judge inputs ``[P, K, 2F]``; rotation errors
    (degrees), RMS displacements (spacings) and verify's fit ``[P, K]`` (inf where padded); which poses
    exist ``[P, K]``; the target's spacing ``[P]`` (in its units: metres on scenes)."""

    inputs: np.ndarray
    errors: np.ndarray
    slides: np.ndarray
    fits: np.ndarray
    valid: np.ndarray
    spacing: np.ndarray

    @property
    def right(self) -> np.ndarray:
        return (self.errors < RIGHT_DEG) & (self.slides < RIGHT_SLIDE)


def load_split(folder: Path) -> Split:
    """A split's pose lists (cached beside it, for today's ``FEATURES``)."""
    cache = folder.parent / f"features-{folder.name}.npz"
    if cache.exists():
        with np.load(cache) as z:
            if "names" in z.files and tuple(z["names"]) == FEATURES and "slides" in z.files:
                return Split(*(z[f] for f in Split._fields))
    rows = []
    for path in sorted(folder.glob("*.npz")):
        with np.load(path) as z:
            spacing = point_spacing(z["target"])
            g = PairGeometry.of(z["source"], z["target"], z["source_normals"], z["target_normals"], spacing)
            R, t = z["rotations"], z["translations"]
            fits = [alignment_score(g.source, g.target, Rk, tk, trees=g.trees, normals=(g.source_normals, g.target_normals))
                    for Rk, tk in zip(R, t)]
            moved = np.einsum("kij,nj->kni", R, z["source"]) + t[:, None] - (z["source"] @ z["rotation"].T + z["translation"])
            x = judge_inputs(pose_features(g, R, t))
            rows.append(Split(x[None], z["errors"][None], np.sqrt((moved**2).sum(-1).mean(1))[None] / spacing,
                              np.asarray(fits)[None], np.ones((1, len(x)), dtype=bool), np.array([spacing])))
    out = _joined(rows)
    np.savez(cache, **out._asdict(), names=np.array(FEATURES))
    return out


def _joined(parts: list[Split]) -> Split:
    """Splits joined along pairs, padded to the most poses (padded poses: inputs 0, errors, slides and
    fits inf, not valid)."""
    k = max(p.inputs.shape[1] for p in parts)
    fill = dict(inputs=0.0, errors=np.inf, slides=np.inf, fits=np.inf, valid=False)
    return Split(*(np.concatenate([np.pad(getattr(p, f), [(0, 0), (0, k - p.inputs.shape[1])] + [(0, 0)] * (getattr(p, f).ndim - 2),
                                          constant_values=fill[f]) for p in parts]) if f in fill
                   else np.concatenate([p.spacing for p in parts]) for f in Split._fields))


def first(scores: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """``[P]``: each pair's highest-scored pose among the ``valid`` (both ``[P, K]``)."""
    return np.where(valid, scores, -np.inf).argmax(1)


def share(picks: np.ndarray, right: np.ndarray) -> float:
    """The share of pairs whose picked pose ``[P]`` is ``right`` ``[P, K]``."""
    return float(np.mean(right[np.arange(len(right)), picks]))


#: The overrides of the judge over the fit that the table compares (``JUDGE_OVERRIDE``).
OVERRIDES = (0.0, 1.0, 2.0, 3.0)


def overridden(judged: np.ndarray, s: Split, override: float) -> np.ndarray:
    """``[P]``: the judge's pick where it scores it more than ``override`` above the fit's pick, else the
    fit's (as verify's ``rank(prefer=, prefer_by=)``)."""
    rows, js = np.arange(len(judged)), np.where(s.valid, judged, -np.inf)
    fit_pick, judge_pick = first(-s.fits, s.valid), js.argmax(1)
    return np.where(js[rows, judge_pick] > js[rows, fit_pick] + override, judge_pick, fit_pick)


def rates(s: Split, picks: np.ndarray, scene: bool) -> str:
    """A cell: the share of pairs whose picked pose is right, within 5°, and on ``scene`` pairs (metres)
    within ``SCENE_RMSE`` RMS."""
    out = [share(picks, s.right), share(picks, s.errors < RIGHT_DEG)]
    if scene:
        out.append(share(picks, s.slides * s.spacing[:, None] < SCENE_RMSE))
    return " / ".join(f"{r:.3f}" for r in out)


#: The margins the flag table compares (``JUDGE_MARGIN``).
MARGINS = (1.0, 1.5, 2.0, 2.5, 3.0, 4.0)


def flag_table(files: list[Path], s: Split, judged: np.ndarray, scene: bool) -> str:
    """A row: the share of wrong picks (> ``WRONG_OBJECT_DEG``; scenes: > ``WRONG_SCAN_DEG`` or slid
    > ``WRONG_SCAN_M`` RMS) and of right ones flagged by the judge's margin below each of ``MARGINS``
    (kept pose as verify's at ``JUDGE_OVERRIDE``; runner-up: the pose the judge scores highest among
    those ``DISTINCT_DEG`` or more from it, as :func:`~equivreg.registration.rank`'s)."""
    kept = overridden(judged, s, defaults.JUDGE_OVERRIDE)
    margins, wrong = [], []
    for k, path in enumerate(files):
        with np.load(path) as z:
            R = torch.from_numpy(z["rotations"])
        n = len(R)
        away = rotation_error_deg(R, R[kept[k]].expand(n, 3, 3)).numpy() >= defaults.DISTINCT_DEG
        margins.append(judged[k, kept[k]] - judged[k, :n][away].max() if away.any() else np.inf)
        e, slid = s.errors[k, kept[k]], s.slides[k, kept[k]] * s.spacing[k]
        wrong.append(e > WRONG_SCAN_DEG or slid > WRONG_SCAN_M if scene else e > WRONG_OBJECT_DEG)
    margins, wrong = np.array(margins), np.array(wrong)
    cells = [" / ".join(f"{np.mean(margins[m] < g):.2f}" if m.any() else "-" for m in (wrong, ~wrong)) for g in MARGINS]
    return f"{np.mean(wrong):.2f} | " + " | ".join(cells)


def fit(x: np.ndarray, right: np.ndarray, valid: np.ndarray, val: Split, hidden: int, epochs: int, seed: int, decay: float) -> Judge:
    """The listwise fit of a two-hidden-layer ReLU network on pairs ``x`` ``[P, K, 2F]``, ``right`` ``[P, K]``
    (``valid``: the poses that exist); the epoch kept is the best on ``val``'s pairs."""
    torch.manual_seed(seed)
    mean, scale = x[valid].mean(0), x[valid].std(0) + 1e-6
    net = torch.nn.Sequential(torch.nn.Linear(x.shape[-1], hidden), torch.nn.ReLU(), torch.nn.Linear(hidden, hidden),
                              torch.nn.ReLU(), torch.nn.Linear(hidden, 1))
    opt = torch.optim.AdamW(net.parameters(), lr=3e-3, weight_decay=decay)
    keep = right.any(1)
    xt = torch.from_numpy((x[keep] - mean) / scale).float()
    rt, vt = torch.from_numpy(right[keep]), torch.from_numpy(valid[keep])
    xv = torch.from_numpy((val.inputs - mean) / scale).float()
    best, state = -1.0, None
    for epoch in range(epochs):
        s = net(xt)[..., 0]
        loss = (torch.logsumexp(s.masked_fill(~vt, -1e9), 1) - torch.logsumexp(s.masked_fill(~rt, -1e9), 1)).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        if epoch % 10 == 9:
            with torch.no_grad():
                r = share(first(net(xv)[..., 0].numpy(), val.valid), val.right)
            if r > best:
                best, state = r, [p.detach().clone() for p in net.parameters()]
    ws = [p.detach().numpy().astype(np.float64) for p in (state or list(net.parameters()))]
    layers = tuple((ws[i].T.copy(), ws[i + 1]) for i in range(0, len(ws), 2))
    print(f"validation: right first at the chosen epoch: {best:.3f}")
    return Judge(layers, mean.astype(np.float64), scale.astype(np.float64))


def report(judge: Judge, splits: dict[str, Split], roots: list[Path], fitted: np.ndarray) -> None:
    """The tables: who picks right on each split (the training split: its ``fitted`` pairs), at each
    override; the judge's margin as a flag."""
    print(f"right: within {RIGHT_DEG:g}° and {RIGHT_SLIDE:g} spacings RMS; scenes: within {SCENE_RMSE:g} m RMS (registration recall)")
    print(f"override o: the judge's pick replaces the fit's where it scores it more than o above (JUDGE_OVERRIDE)\n")
    print("| split | pairs | any right pose | verify's fit | judge | " + " | ".join(f"override {o:g}" for o in OVERRIDES)
          + " |\n" + "|---" * (5 + len(OVERRIDES)) + "|")
    judged = {name: np.stack([judge.network(p) for p in split.inputs]) for name, split in splits.items()}
    for name, split in splits.items():
        rows = fitted if name == "train" else slice(None)
        s, js, scene = Split(*(f[rows] for f in split)), judged[name][rows], "3dmatch" in name
        cells = [rates(s, first(p, s.valid), scene) for p in (-s.fits, js)] + [rates(s, overridden(js, s, o), scene) for o in OVERRIDES]
        print(f"| {name} | {len(s.inputs)} | {np.mean(s.right.any(1)):.3f} | " + " | ".join(cells) + " |")
    print("\n(each cell: right first / within 5° / on 3DMatch also within 0.2 m)\n")
    print(f"The judge's margin as a flag (JUDGE_MARGIN; override {defaults.JUDGE_OVERRIDE:g}): wrong results flagged / right ones flagged\n")
    print("| split | wrong | " + " | ".join(f"margin < {g:g}" for g in MARGINS) + " |\n" + "|---" * (2 + len(MARGINS)) + "|")
    for name, split in splits.items():
        files = [f for r in (roots if name == "train" else roots[:1]) for f in sorted((r / name).glob("*.npz"))]
        print(f"| {name} | {flag_table(files, split, judged[name], '3dmatch' in name)} |")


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
    train = splits["train"]
    order = np.random.default_rng(a.seed).permutation(len(train.inputs))
    nv = int(a.validation * len(order))
    v, t = order[:nv], order[nv:]
    judge = fit(train.inputs[t], train.right[t], train.valid[t], Split(*(f[v] for f in train)), a.hidden, a.epochs, a.seed, a.decay)
    print(f"{len(FEATURES)} features; {len(t)} training pairs, {nv} for validation\n")
    report(judge, splits, roots, t)
    if a.out:
        judge.save(a.out, recipe=f"benchmarks/judge_fit.py --data {a.data} --hidden {a.hidden} --epochs {a.epochs} --decay {a.decay} --seed {a.seed}")
        print(f"saved {a.out}")


if __name__ == "__main__":
    main()
