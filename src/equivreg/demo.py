"""``equivreg demo``: the paper's rotated-copy experiment on embedded procedural shapes (no data needed)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from .data.shapes import SHAPE_FAMILIES, procedural_points
from .data.perturb import make_pair
from .geometry import rotation_error_deg
from .models import EquivRegModel
from .registration import register_many

__all__ = ["DEMO_ANGLES", "DemoResult", "run_demo", "format_demo"]

DEMO_ANGLES = (0, 30, 60, 90, 120, 150, 180)


@dataclass(frozen=True)
class DemoResult:
    model: str
    trained: bool
    points: int
    trials: int
    angles: tuple[int, ...]
    shapes: tuple[str, ...]
    errors_deg: np.ndarray  # [shapes, angles, trials]
    translation_errors: np.ndarray  # [shapes, angles, trials]
    confidence: np.ndarray  # [shapes, angles, trials]
    seconds_per_pair: float


def run_demo(
    model: EquivRegModel, *, trials: int = 4, points: int = 1024, seed: int = 0, angles: tuple[int, ...] = DEMO_ANGLES
) -> DemoResult:
    """Register rotated, permuted and translated copies of each asymmetric procedural shape.

    Rotations follow the paper's protocol (random axis, angle uniform up to the column's maximum).
    All pairs go through one batched :func:`~equivreg.register_many` call.
    """
    shapes = tuple(name for name, fam in SHAPE_FAMILIES.items() if not fam.symmetric)
    rng = np.random.default_rng(seed)
    pairs, truth = [], []
    for s, shape in enumerate(shapes):
        cloud = procedural_points(shape, seed=seed + s, n=points)
        for angle in angles:
            for _ in range(trials):
                pair = make_pair(cloud, rng, max_angle_deg=float(angle), n_source=points, same_points=True, translation=1.0)
                pairs.append((cloud, pair.target))  # the same array object: encoded once per shape
                truth.append((pair.rotation, pair.translation))
    results = register_many(pairs, model=model, points=points, seed=seed)
    shape_ = (len(shapes), len(angles), trials)
    R_est = torch.from_numpy(np.stack([r.rotation for r in results]))
    R_gt = torch.from_numpy(np.stack([R for R, _ in truth]))
    errors = rotation_error_deg(R_est, R_gt).numpy().reshape(shape_)
    t_err = np.array([np.linalg.norm(r.translation - t) for r, (_, t) in zip(results, truth)]).reshape(shape_)
    conf = np.array([r.confidence for r in results]).reshape(shape_)
    return DemoResult(
        model=model.name,
        trained=model.trained,
        points=points,
        trials=trials,
        angles=tuple(angles),
        shapes=shapes,
        errors_deg=errors,
        translation_errors=t_err,
        confidence=conf,
        seconds_per_pair=results[0].seconds,
    )


def _fmt(x: float) -> str:
    return f"{x:8.2e}" if x < 0.01 else f"{x:8.3f}"


def format_demo(res: DemoResult) -> str:
    """The paper-style table: rows conditions × shapes, columns max initial angle, mean error in degrees."""
    status = "trained" if res.trained else "untrained seeded init"
    w = max(len(s) for s in (*res.shapes, "all shapes")) + 2
    lines = [
        f"equivreg demo: model {res.model} ({status}), {res.points} points per cloud, "
        f"{res.trials} random rotations per shape and column",
        "Mean rotation error after registration (degrees); columns: max initial rotation angle",
        "",
        f"{'condition':<14}{'shape':<{w}}" + "".join(f"{a:>9}" for a in res.angles),
    ]
    for i, shape in enumerate(res.shapes):
        lines.append(f"{'rotated copy':<14}{shape:<{w}}" + "".join(f" {_fmt(v)}" for v in res.errors_deg[i].mean(axis=-1)))
    lines.append(f"{'rotated copy':<14}{'all shapes':<{w}}" + "".join(f" {_fmt(v)}" for v in res.errors_deg.mean(axis=(0, 2))))
    lines += [
        "",
        f"worst rotation error {res.errors_deg.max():.2e} deg; worst translation error {res.translation_errors.max():.2e}; "
        f"mean confidence {res.confidence.mean():.3f}; {res.seconds_per_pair * 1e3:.1f} ms per pair (batched)",
    ]
    return "\n".join(lines)
