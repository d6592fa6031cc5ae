"""``equivreg demo``: the paper's rotated-copy experiment on embedded procedural shapes (no data needed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .data.shapes import SHAPE_FAMILIES, procedural_points
from .data.perturb import CONDITIONS, make_pair
from .geometry import rotation_error_deg
from .models import EquivRegModel
from .registration import register_many

__all__ = ["DEMO_ANGLES", "DEMO_CONDITIONS", "DemoResult", "run_demo", "format_demo"]

DEMO_ANGLES = (0, 30, 60, 90, 120, 150, 180)


#: Conditions the demo can show: rotated copies (exact for any model), and for trained models the
#: paper's noisy (σ = 0.01 on both) and independently resampled pairs.
DEMO_CONDITIONS = ("copy", "noise", "resample")


@dataclass(frozen=True)
class DemoResult:
    model: str
    trained: bool
    points: int
    trials: int
    angles: tuple[int, ...]
    shapes: tuple[str, ...]
    conditions: tuple[str, ...]
    errors_deg: np.ndarray  # [conditions, shapes, angles, trials]
    translation_errors: np.ndarray  # [conditions, shapes, angles, trials]
    fitness: np.ndarray  # [conditions, shapes, angles, trials]
    seconds_per_pair: float


def run_demo(
    model: EquivRegModel, *, trials: int = 4, points: int = 1024, seed: int = 0, angles: tuple[int, ...] = DEMO_ANGLES,
    conditions: tuple[str, ...] | None = None, progress: bool = False,
) -> DemoResult:
    """Register pairs of each asymmetric procedural shape under each condition, at every max angle.

    Rotations follow the paper's protocol (random axis, angle uniform up to the column's maximum),
    targets are also translated. ``conditions`` defaults to ``("copy",)`` for an untrained model
    and to all of :data:`DEMO_CONDITIONS` for a trained one. One batched
    :func:`~equivreg.register_many` call registers every pair (``progress``: its bars on stderr, on a terminal).
    """
    conditions = conditions or (DEMO_CONDITIONS if model.trained else ("copy",))
    unknown = set(conditions) - set(DEMO_CONDITIONS)
    if unknown:
        raise ValueError(f"unknown demo conditions {sorted(unknown)}: choose from {', '.join(DEMO_CONDITIONS)}")
    shapes = tuple(name for name, fam in SHAPE_FAMILIES.items() if not fam.symmetric)
    rng = np.random.default_rng(seed)
    pairs, truth = [], []
    for cond in conditions:
        for s, shape in enumerate(shapes):
            dense = procedural_points(shape, seed=seed + s, n=points if cond == "copy" else 4 * points)
            for angle in angles:
                for _ in range(trials):
                    if cond == "copy":  # the same array object as source: encoded once per shape
                        pair = make_pair(dense, rng, max_angle_deg=float(angle), n_source=points, same_points=True, translation=1.0)
                        pairs.append((dense, pair.target))
                    else:
                        pair = CONDITIONS[cond](dense, rng, float(angle), points)
                        pairs.append((pair.source, pair.target))
                    truth.append((pair.rotation, pair.translation))
    results = register_many(pairs, model=model, points=points, seed=seed, progress=progress)
    shape_ = (len(conditions), len(shapes), len(angles), trials)
    R_est = torch.from_numpy(np.stack([r.rotation for r in results]))
    R_gt = torch.from_numpy(np.stack([R for R, _ in truth]))
    errors = rotation_error_deg(R_est, R_gt).numpy().reshape(shape_)
    t_err = np.array([np.linalg.norm(r.translation - t) for r, (_, t) in zip(results, truth)]).reshape(shape_)
    fit = np.array([r.fitness for r in results]).reshape(shape_)
    return DemoResult(
        model=model.name,
        trained=model.trained,
        points=points,
        trials=trials,
        angles=tuple(angles),
        shapes=shapes,
        conditions=tuple(conditions),
        errors_deg=errors,
        translation_errors=t_err,
        fitness=fit,
        seconds_per_pair=results[0].seconds,
    )


def _fmt(x: float) -> str:
    return f"{x:8.2e}" if x < 0.01 else f"{x:8.3f}"


def format_demo(res: DemoResult) -> str:
    """The paper-style table: rows condition × shape, columns max initial angle, mean error in degrees."""
    status = "trained" if res.trained else "untrained seeded init"
    w = max(len(s) for s in (*res.shapes, "all shapes")) + 2
    lines = [
        f"equivreg demo: model {res.model} ({status}), {res.points} points per cloud, "
        f"{res.trials} random rotations per shape and column",
        "Mean rotation error after registration (degrees); columns: max initial rotation angle",
        "",
        f"{'condition':<14}{'shape':<{w}}" + "".join(f"{a:>9}" for a in res.angles),
    ]
    for c, cond in enumerate(res.conditions):
        label = {"copy": "rotated copy", "noise": "noise 0.01", "resample": "resampled"}[cond]
        for i, shape in enumerate(res.shapes):
            lines.append(f"{label:<14}{shape:<{w}}" + "".join(f" {_fmt(v)}" for v in res.errors_deg[c, i].mean(axis=-1)))
        lines.append(f"{label:<14}{'all shapes':<{w}}" + "".join(f" {_fmt(v)}" for v in res.errors_deg[c].mean(axis=(0, 2))))
    copies = res.conditions.index("copy") if "copy" in res.conditions else None
    lines.append("")
    if copies is not None:
        lines.append(
            f"rotated copies: worst rotation error {res.errors_deg[copies].max():.2e} deg, "
            f"worst translation error {res.translation_errors[copies].max():.2e}"
        )
    lines.append(f"mean fitness {res.fitness.mean():.3f}; {res.seconds_per_pair * 1e3:.1f} ms per pair (batched)")
    if not res.trained:
        lines.append("(an untrained model is exact for rotated copies only: noisy or resampled clouds need trained weights)")
    return "\n".join(lines)
