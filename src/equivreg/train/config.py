"""Training configuration: one TOML or YAML file, every field documented here.

Example (``equivreg/train/configs/small.toml`` is the shipped CPU preset)::

    preset = "small"            # encoder + decoder architecture (paper, paper-c342, small, tiny)
    run_dir = "runs/small"      # checkpoints, metrics.csv, TensorBoard events
    seed = 0
    [data]
    sources = ["data/mn10vox", "data/sh3d", "procedural:512"]   # prepared folders or any source
    val_fraction = 0.05         # shapes held out for validation (seeded)
    [stage1]                    # occupancy only
    steps = 4000
    ...

Stages run in order 1 → 2 → 3 with one global step counter; a stage with ``steps = 0`` is skipped.
"""

from __future__ import annotations

import dataclasses
import math
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputError

__all__ = ["StageConfig", "DataConfig", "ValConfig", "TrainConfig", "load_config", "CONFIG_DIR"]

CONFIG_DIR = Path(__file__).resolve().parent / "configs"


@dataclass(frozen=True)
class StageConfig:
    """One training stage.

    Attributes:
        steps: optimiser steps of this stage (0 skips it).
        batch_size: shapes (stage 1) or pairs (stages 2, 3) per step (per process under DDP).
        points: ``[low, high]``: each batch draws its point count uniformly in this range
            (the paper: 1024 in stage 1; stage 2 ``n ~ U[400, 1200]`` per cloud).
        queries: occupancy queries per cloud (the paper: 2048).
        noise: Gaussian noise σ on the input points (the paper: 0.01).
        lr: Adam learning rate (at the stage's start).
        lr_min: if set, the learning rate follows a cosine from ``lr`` down to ``lr_min`` over the
            stage's steps; unset keeps ``lr`` constant.
        occupancy_weight: weight of the occupancy BCE (0 in stage 3: registration only).
        registration_weight: weight of the chordal loss ‖R_gtᵀ R − I‖²_F (0 in stage 1).
        consistency_weight: weight of :func:`~equivreg.train.consistency_loss`
            ``‖Q_t − Q_s R_gtᵀ‖² / ½(‖Q_s‖² + ‖Q_t‖²)`` (stages 2, 3): a direct, per-channel signal.
        conditioning_weight: weight of :func:`~equivreg.train.conditioning_loss` on both clouds'
            features (stages 2, 3): pushes ``s3 / s1`` of ``Q`` up to ``conditioning_target``.
        conditioning_target: the singular-value ratio above which the conditioning term is zero.
        match_points: stages 2, 3: both clouds of a pair get the same (random) count, as ``register``
            samples them by default (``match_points``); ``false`` draws each cloud's count on its own,
            so that pairs also differ in density.
        fps: draw input points by farthest-point sampling, as ``register`` does (a density lever);
            ``false`` draws them uniformly at random, as the paper.
    """

    steps: int = 0
    batch_size: int = 8
    points: tuple[int, int] = (1024, 1024)
    queries: int = 2048
    noise: float = 0.01
    lr: float = 1e-4
    lr_min: float | None = None
    occupancy_weight: float = 1.0
    registration_weight: float = 0.0
    consistency_weight: float = 0.0
    conditioning_weight: float = 0.0
    conditioning_target: float = 0.25
    match_points: bool = False
    fps: bool = False

    def __post_init__(self) -> None:
        lo, hi = self.points
        if self.steps < 0 or self.batch_size < 1 or not 21 <= lo <= hi or self.queries < 1 or self.lr <= 0:
            raise InputError(f"bad stage settings: {self}")
        if self.lr_min is not None and not 0 <= self.lr_min <= self.lr:
            raise InputError(f"lr_min must lie in [0, lr]: {self}")
        if not 0 < self.conditioning_target <= 1:
            raise InputError(f"conditioning_target must lie in (0, 1]: {self}")
        if min(self.occupancy_weight, self.registration_weight, self.consistency_weight, self.conditioning_weight) < 0:
            raise InputError(f"loss weights must be >= 0: {self}")

    def learning_rate(self, step_in_stage: int) -> float:
        """The learning rate of this stage's step ``step_in_stage`` (0-based)."""
        if self.lr_min is None:
            return self.lr
        t = min(max(step_in_stage / max(self.steps, 1), 0.0), 1.0)
        return self.lr_min + 0.5 * (self.lr - self.lr_min) * (1.0 + math.cos(math.pi * t))


@dataclass(frozen=True)
class DataConfig:
    """Where shapes come from.

    Attributes:
        sources: prepared OccNet folders (``equivreg prepare`` output) or any source that
            :func:`equivreg.data.open_dataset` takes (e.g. ``"procedural:256"``, labelled on access).
        split: keep only this split of sources that have splits (``"train"``: ModelNet's official
            split); sources without splits (procedural, furniture) give all their shapes. ``None``: all.
        val_fraction: fraction of the shapes held out (seeded) for validation.
        scans: a 7-Scenes sequence folder for stage 3 (real scans, registration loss only).
        workers: DataLoader worker processes.
    """

    sources: tuple[str, ...] = ("procedural:64",)
    split: str | None = None
    val_fraction: float = 0.05
    scans: str | None = None
    workers: int = 1


@dataclass(frozen=True)
class ValConfig:
    """Validation every ``every`` steps on ``shapes`` held-out shapes: occupancy IoU and the mean
    rotation error of independently resampled pairs (``points`` each) at random rotations."""

    every: int = 500
    shapes: int = 32
    points: int = 1024

    def __post_init__(self) -> None:
        if min(self.every, self.shapes) < 1 or self.points < 21:
            raise InputError(f"bad validation settings: {self}")


@dataclass(frozen=True)
class TrainConfig:
    """A whole run. ``checkpoint_every`` bounds the work lost to a kill (in steps)."""

    preset: str = "small"
    run_dir: str = "runs/small"
    init_from: str | None = None  # start a new run from these weights (a path or a shipped name)
    seed: int = 0
    threads: int | None = None  # torch threads per process (default: torch's choice)
    checkpoint_every: int = 100
    compile: bool = False  # torch.compile the encoder and decoder
    data: DataConfig = field(default_factory=DataConfig)
    val: ValConfig = field(default_factory=ValConfig)
    stage1: StageConfig = field(default_factory=lambda: StageConfig(steps=1000, batch_size=16))
    stage2: StageConfig = field(
        default_factory=lambda: StageConfig(steps=1000, batch_size=8, points=(400, 1200), registration_weight=1.0)
    )
    stage3: StageConfig = field(default_factory=lambda: StageConfig(steps=0, occupancy_weight=0.0, registration_weight=1.0))

    def __post_init__(self) -> None:
        if self.checkpoint_every < 1:
            raise InputError(f"checkpoint_every must be >= 1, got {self.checkpoint_every}")
        if self.stage1.steps and self.stage1.registration_weight:
            raise InputError("stage 1 trains occupancy only: its registration_weight must be 0")
        if self.stage3.steps and self.stage3.occupancy_weight:
            raise InputError("stage 3 (real scans) has no occupancy labels: its occupancy_weight must be 0")

    @property
    def stages(self) -> list[tuple[int, StageConfig]]:
        return [(i, s) for i, s in ((1, self.stage1), (2, self.stage2), (3, self.stage3)) if s.steps > 0]

    @property
    def total_steps(self) -> int:
        return sum(s.steps for _, s in self.stages)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


def _build(cls, raw: dict[str, Any], where: str):
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = set(raw) - set(fields)
    if unknown:
        raise InputError(f"{where}: unknown settings {sorted(unknown)}; known: {sorted(fields)}")
    kwargs = {}
    for name, value in raw.items():
        sub = {"data": DataConfig, "val": ValConfig, "stage1": StageConfig, "stage2": StageConfig, "stage3": StageConfig}
        if cls is TrainConfig and name in sub:
            if value is None:  # an empty YAML section
                value = {}
            if not isinstance(value, dict):
                raise InputError(f"{where}: [{name}] must be a table of settings")
            base = dataclasses.asdict(getattr(TrainConfig(), name))
            value = _build(sub[name], {**base, **value}, f"{where} [{name}]")
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except TypeError as exc:
        raise InputError(f"{where}: {exc}") from None


def load_config(path_or_name: str | Path, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Read a TOML or YAML config file, or a shipped one by name (``small``, ``tiny``, ``paper-gpu``...)."""
    path = Path(path_or_name)
    if not path.exists() and (CONFIG_DIR / f"{path_or_name}.toml").is_file():
        path = CONFIG_DIR / f"{path_or_name}.toml"
    if not path.is_file():
        shipped = ", ".join(sorted(p.stem for p in CONFIG_DIR.glob("*.toml")))
        raise InputError(f"{path}: no such config file (shipped configs: {shipped})")
    text = path.read_text()
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            import yaml

            raw = yaml.safe_load(text) or {}
        else:
            raw = tomllib.loads(text)
    except Exception as exc:  # tomllib.TOMLDecodeError, yaml.YAMLError
        raise InputError(f"{path}: cannot parse ({str(exc).splitlines()[0]})") from None
    if not isinstance(raw, dict):
        raise InputError(f"{path}: expected a table of settings")
    for key, value in (overrides or {}).items():
        raw[key] = value
    return _build(TrainConfig, raw, str(path))
