"""What a fit score can tell on partial pairs: every pose polished, scored by several criteria, offline.

    .venv/bin/python benchmarks/replay_partial.py [--suite modelnet-partial] [--asymmetric] [--limit 40] [--seed 7]

Per pair (at 180°, ``make_cases`` with ``--seed``; the page uses seed 0): the principal-frame and
search rotations (``align="search"``) and the FPFH-RANSAC poses (of the clouds as given, seed 0), all
polished by ``verify``'s polish but none pruned. Prints how many pairs have any pose within 10° of the truth, and for each fit
criterion the recall@5° of the pose it ranks first; then how much better the kept pose fits than the
best right one where it is wrong, and how well the runner-up ratio (kept fit / best fit ≥ 10° away)
flags wrong picks. Distances are in target point spacings.

The learned features as the judge (``--weights``, trained against untrained): a pose ``R`` is scored by
how far the target's feature is from the source's turned by it, ``‖Q_t − Q_s Rᵀ‖² / ½(‖Q_s‖² + ‖Q_t‖²)``
(the training's consistency term), alone or among the poses that fit within ``--tolerances`` of the best
(``FIT_TOLERANCE``). A judge is worth its keep where it beats the fit at some tolerance, trained against untrained.

A model's learned per-point descriptors (``--descriptors W``): their RANSAC poses join the starts, and a
pose is also scored by how well the descriptors agree across it — the mean, over both clouds' points, of
the cosine similarity of a point's descriptor and its nearest neighbour's in the other cloud where that
lies within ``AGREE_WITHIN`` spacings (0 elsewhere): the overlap, weighted by whether its local shapes match.
"""

from __future__ import annotations

import argparse

import numpy as np
import torch
from scipy.spatial import cKDTree

from equivreg.cloud import estimate_normals, normalize_cloud, point_spacing, principal_frames
from equivreg.evaluate.benchmark import WRONG_OBJECT_DEG, make_cases
from equivreg.evaluate.metrics import rotation_errors
from equivreg.geometry import rotation_error_deg
from equivreg.models import load_model
from equivreg.registration import RegistrationOptions, defaults
from equivreg.registration.correspondence import descriptor_poses
from equivreg.registration.hypotheses import frame_rotations, search_rotations
from equivreg.registration.pipeline import prepared_model
from equivreg.registration.refine import _polish


def trimmed(d: np.ndarray, f: float) -> float:
    return float(np.sort(d)[: max(1, int(f * len(d)))].mean())


#: name -> score of one pose from its four distance arrays (lower is better); the first is ``verify``'s.
CRITERIA = {
    f"point-to-plane, trim {defaults.TRIM} (verify's)": lambda d: 0.5 * (trimmed(d["pf"], defaults.TRIM) + trimmed(d["pb"], defaults.TRIM)),
    "point-to-plane, trim 0.7": lambda d: 0.5 * (trimmed(d["pf"], 0.7) + trimmed(d["pb"], 0.7)),
    "point-to-plane, trim 0.5": lambda d: 0.5 * (trimmed(d["pf"], 0.5) + trimmed(d["pb"], 0.5)),
    f"point distance, trim {defaults.TRIM}": lambda d: 0.5 * (trimmed(d["df"], defaults.TRIM) + trimmed(d["db"], defaults.TRIM)),
    "point distance, trim 0.5": lambda d: 0.5 * (trimmed(d["df"], 0.5) + trimmed(d["db"], 0.5)),
    "fitness within 1 spacing (both ways)": lambda d: -np.mean(d["df"] <= 1) - np.mean(d["db"] <= 1),
    "fitness within 3 spacings (both ways)": lambda d: -np.mean(d["df"] <= 3) - np.mean(d["db"] <= 3),
}


#: Nearest neighbours within this many target spacings count in the descriptors' agreement.
AGREE_WITHIN = 2.0


def agreement(d: dict[str, np.ndarray], desc: tuple[np.ndarray, np.ndarray]) -> float:
    """Minus the descriptors' agreement across a pose (lower is better, as the other criteria)."""
    d_s, d_t = desc
    forward = np.where(d["df"] <= AGREE_WITHIN, (d_s * d_t[d["it"]]).sum(1), 0.0)
    back = np.where(d["db"] <= AGREE_WITHIN, (d_t * d_s[d["js"]]).sum(1), 0.0)
    return -0.5 * (forward.mean() + back.mean())


#: Poses fitting within this factor of the best one are ranked by the features' residual (``--tolerances``).
FIT_TOLERANCE = 1.1


def feature_residuals(model, case, rotations: np.ndarray) -> np.ndarray:
    """Per pose ``[K]``: ``‖Q_t − Q_s Rᵀ‖² / ½(‖Q_s‖² + ‖Q_t‖²)`` of ``model``'s features (float64)."""
    with torch.no_grad():
        qs, qt = (model.encode(torch.from_numpy(normalize_cloud(c)[0])[None])[0].numpy()
                  for c in (case.pair.source, case.pair.target))
    return np.sum((qt - qs @ rotations.transpose(0, 2, 1)) ** 2, axis=(1, 2)) / (0.5 * (np.sum(qs**2) + np.sum(qt**2)))


def pair_poses(case, describe=None) -> tuple[np.ndarray, np.ndarray, list[dict[str, np.ndarray]], np.ndarray]:
    """Every polished pose of a case: rotations ``[K, 3, 3]``, their errors ``[K]``, distances and
    translations ``[K, 3]`` (with ``describe``, its descriptors' RANSAC poses too)."""
    src, tgt = case.pair.source, case.pair.target
    ns, nt = estimate_normals(src), estimate_normals(tgt)
    (vs, axs), (vt, axt) = principal_frames(src), principal_frames(tgt)
    rots = np.concatenate([frame_rotations(vs, axs, vt, axt), search_rotations(axs, axt)])
    found = descriptor_poses(src, tgt, normals=(ns, nt), seed=0)
    if describe is not None:
        found = np.concatenate([found, descriptor_poses(src, tgt, describe=describe, seed=0).reshape(-1, 4, 4)])
    starts_R = np.concatenate([rots, found[:, :3, :3]])
    starts_t = np.concatenate([tgt.mean(0) - np.einsum("kij,j->ki", rots, src.mean(0)), found[:, :3, 3]])
    spacing = point_spacing(tgt)
    R, t, _ = _polish(src, tgt, starts_R, translations=starts_t, target_normals=nt, steps=defaults.POLISH_STEPS, spacing=spacing,
                      prune=False)  # every criterion sees every pose polished
    tree_s, tree_t = cKDTree(src), cKDTree(tgt)
    dists = []
    for Rk, tk in zip(R, t):
        moved, back = src @ Rk.T + tk, (tgt - tk) @ Rk
        (df, it), (db, js) = tree_t.query(moved), tree_s.query(back)
        dists.append({"df": df / spacing, "db": db / spacing, "it": it, "js": js,
                      "pf": np.abs(((moved - tgt[it]) * nt[it]).sum(1)) / spacing,
                      "pb": np.abs(((back - src[js]) * ns[js]).sum(1)) / spacing})
    return R, rotation_errors(R, np.broadcast_to(case.pair.rotation, R.shape)), dists, t


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suite", default="modelnet-partial")
    ap.add_argument("--asymmetric", action="store_true")
    ap.add_argument("--limit", type=int, default=40)
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--weights", default="tiny,init:tiny", help="comma-separated weights whose features judge too ('' for none)")
    ap.add_argument("--tolerances", default=str(FIT_TOLERANCE), help="comma-separated fit factors within which the features judge")
    ap.add_argument("--descriptors", help="weights whose learned descriptors propose poses too and judge by their agreement")
    a = ap.parse_args()
    describe = None
    if a.descriptors:
        describe = prepared_model(a.descriptors, RegistrationOptions(descriptors="learned"))[2]
    cases, label = make_cases(a.suite, (180.0,), limit=a.limit, seed=a.seed, asymmetric=a.asymmetric)
    pairs = [pair_poses(c, describe) for c in cases]
    print(f"{a.suite}{' --asymmetric' if a.asymmetric else ''}: {label}; 180°, seed {a.seed}")
    print(f"pairs with any polished pose within 10° of the truth: {sum(e.min() < WRONG_OBJECT_DEG for _, e, _, _ in pairs)} of {len(pairs)}")
    print("\n| criterion | recall@5° of its first pose | median error (°) |\n|---|---|---|")
    for name, score in CRITERIA.items():
        picked = [e[int(np.argmin([score(d) for d in ds]))] for _, e, ds, _ in pairs]
        print(f"| {name} | {np.mean(np.array(picked) < 5):.2f} | {np.median(picked):.1f} |")
    verify_score = next(iter(CRITERIA.values()))
    fits = [np.array([verify_score(d) for d in ds]) for _, _, ds, _ in pairs]  # per pair, per pose
    for tol in map(float, a.tolerances.split(",")):  # the ceiling of any judge among those poses
        best = [e[s <= tol * s.min()].min() for (_, e, _, _), s in zip(pairs, fits)]
        print(f"| a perfect judge among poses fitting within {tol}× the best | {np.mean(np.array(best) < 5):.2f} | {np.median(best):.1f} |")
    if describe is not None:
        descs = [describe(c.pair.source, c.pair.target) for c in cases]
        for tol in (None, *map(float, a.tolerances.split(","))):
            picked = []
            for (_, e, ds, _), s, desc in zip(pairs, fits, descs):
                agree = np.array([agreement(d, desc) for d in ds])
                picked.append(e[int(np.argmin(np.where(s > (tol or np.inf) * s.min(), np.inf, agree)))])
            name = f"`{a.descriptors}` descriptors' agreement" + (f" among poses fitting within {tol}× the best" if tol else " alone")
            print(f"| {name} | {np.mean(np.array(picked) < 5):.2f} | {np.median(picked):.1f} |")
    for weights in filter(None, a.weights.split(",")):
        model = load_model(weights).double().eval()
        residuals = [feature_residuals(model, case, R) for case, (R, _, _, _) in zip(cases, pairs)]
        for tol in (None, *map(float, a.tolerances.split(","))):
            picked = []
            for (_, e, _, _), s, res in zip(pairs, fits, residuals):
                picked.append(e[int(np.argmin(np.where(s > (tol or np.inf) * s.min(), np.inf, res)))])
            name = f"`{weights}` features" + (f" among poses fitting within {tol}× the best" if tol else " alone")
            print(f"| {name} | {np.mean(np.array(picked) < 5):.2f} | {np.median(picked):.1f} |")
    ratios, overlap, runner, wrong = [], [], [], []
    for (R, e, ds), s in zip(pairs, fits):
        b = int(np.argmin(s))
        away = rotation_error_deg(torch.from_numpy(R), torch.from_numpy(R[b]).expand(len(R), 3, 3)).numpy() >= defaults.DISTINCT_DEG
        runner.append(s[b] / s[away].min() if away.any() else 0.0)
        wrong.append(e[b] > WRONG_OBJECT_DEG)
        if wrong[-1] and (e < WRONG_OBJECT_DEG).any():
            r = np.flatnonzero(e < WRONG_OBJECT_DEG)[int(np.argmin(s[e < WRONG_OBJECT_DEG]))]  # the best-fitting right pose
            ratios.append(s[r] / s[b])
            overlap.append([0.5 * (np.mean(ds[k]["df"] <= 3) + np.mean(ds[k]["db"] <= 3)) for k in (b, r)])
    runner, wrong = np.array(runner), np.array(wrong)
    print(f"\nwrong picks (> 10°): {wrong.sum()}; where a right pose existed, its best fit / the kept one's: "
          f"10/50/90 % = {np.percentile(ratios, [10, 50, 90]).round(2).tolist() if ratios else '-'}")
    if overlap:
        o = np.median(overlap, axis=0)
        print(f"  their overlap (share within 3 spacings, both ways), median: kept {o[0]:.2f}, best right {o[1]:.2f}")
    print("runner-up ratio ≥ r as a flag: catches / false flags")
    for r in (0.7, 0.8, 0.9, 0.95):
        caught, false = (f"{np.mean(runner[m] >= r):.2f}" if m.any() else "-" for m in (wrong, ~wrong))
        print(f"  r = {r:.2f}: {caught} / {false}")


if __name__ == "__main__":
    main()
