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
import types
import typing
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import InputError
from ..registration.defaults import MAX_SEED
from ..models import DECODER_PRESETS, ENCODER_PRESETS

__all__ = ["StageConfig", "DataConfig", "ValConfig", "TrainConfig", "load_config", "CONFIG_DIR"]

CONFIG_DIR = Path(__file__).resolve().parent / "configs"

#: Points per cloud: more than the encoder's k-NN graph takes (``EncoderConfig.k`` neighbours).
MIN_POINTS = max(c.k for c in ENCODER_PRESETS.values()) + 1
#: Ceilings of single settings, ~50-100x the paper's (batch 24, 1200 points, 2048 queries): they turn
#: a typo such as ``1e12`` into an error naming the range; :data:`MAX_STEP_BYTES` bounds their product.
MAX_BATCH_SIZE = 4096
MAX_POINTS = 100_000
MAX_QUERIES = 100_000
#: Activation memory of a training step (forward + backward, float32) per input point and encoder
#: channel ``H``, and per occupancy query and decoder channel; the largest of the presets' peak-RSS
#: growth measured on CPU (2026-12): tiny 1.4 KiB/H per point, small 1.1, paper 1.05; per query
#: tiny 0.12 KiB (simple decoder), small 0.21, paper 0.23 (cbn).
STEP_BYTES_PER_POINT_CHANNEL = 1536
STEP_BYTES_PER_QUERY_CHANNEL = 256
#: One step must fit an 80 GiB GPU (H100) or a 128 GiB host with room left for the weights, the
#: optimiser state and the allocator's slack (the paper-gpu preset needs ~15 GiB).
MAX_STEP_BYTES = 64 * 2**30
# Seeds fit 32 bits (registration.defaults.MAX_SEED), so that the loaders' seeds are valid torch and NumPy seeds.


@dataclass(frozen=True)
class _Range:
    """The interval a numeric setting (each element of a tuple) must lie in; ``None``: unbounded.

    >>> 0 in _Range(0, open_lo=True), 1 in _Range(0, 1), float("nan") in _Range(), 10**400 in _Range(0)
    (False, True, False, True)
    """

    lo: float | None = None
    hi: float | None = None
    open_lo: bool = False
    open_hi: bool = False

    def __contains__(self, x: float) -> bool:
        above = self.lo is None or x > self.lo or (x == self.lo and not self.open_lo)
        below = self.hi is None or x < self.hi or (x == self.hi and not self.open_hi)
        return (not isinstance(x, float) or math.isfinite(x)) and above and below

    def __str__(self) -> str:
        """`` in [1, 4096]``, `` > 0``..., or nothing when unbounded."""
        if self.lo is None:
            return ""
        if self.hi is None:
            return f" {'>' if self.open_lo else '>='} {self.lo}"
        return f" in {'(' if self.open_lo else '['}{self.lo}, {self.hi}{')' if self.open_hi else ']'}"


def _setting(default: Any, lo: float | None = None, hi: float | None = None, *, open_lo: bool = False, open_hi: bool = False) -> Any:
    """A dataclass field whose numbers must lie in ``lo .. hi`` (closed unless ``open_*``)."""
    return field(default=default, metadata={"range": _Range(lo, hi, open_lo, open_hi)})


_KIND_NAMES = {int: ("an integer", "integers"), float: ("a number", "numbers"), bool: ("true or false", "booleans"), str: ("a string", "strings")}


def _is_kind(value: Any, hint: Any) -> bool:
    """Whether ``value`` has the annotated type ``hint`` (an int is a float too; a bool is no number)."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is types.UnionType:
        return any(_is_kind(value, a) for a in args)
    if origin is tuple:
        if not isinstance(value, tuple):
            return False
        if args[-1] is Ellipsis:
            return all(_is_kind(v, args[0]) for v in value)
        return len(value) == len(args) and all(_is_kind(v, a) for v, a in zip(value, args))
    if hint in (int, float) and isinstance(value, bool):
        return False
    return isinstance(value, (int, float) if hint is float else hint)


def _describe(hint: Any, allowed: _Range) -> str:
    """What a field takes, in words: ``an integer in [1, 4096]``, ``a number >= 0 (or unset)``..."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is types.UnionType:
        return f"{_describe(next(a for a in args if a is not type(None)), allowed)} (or unset)"
    if origin is tuple:
        plural = _KIND_NAMES[args[0]][1]
        return f"a list of {plural}{allowed}" if args[-1] is Ellipsis else f"a list of {len(args)} {plural}{allowed}"
    return f"{_KIND_NAMES[hint][0]}{allowed}" if hint in _KIND_NAMES else f"a table of {hint.__name__} settings"


def _show(value: Any) -> str:
    """A setting as the error message quotes it (tuples as lists)."""
    return repr(list(value) if isinstance(value, tuple) else value)


def _check_fields(obj: Any) -> None:
    """Refuse (:class:`InputError`) a field of ``obj`` of the wrong type, not finite or out of its range."""
    hints = typing.get_type_hints(type(obj))
    for f in dataclasses.fields(obj):
        value, hint, allowed = getattr(obj, f.name), hints[f.name], f.metadata.get("range", _Range())
        numbers = [v for v in (value if isinstance(value, tuple) else (value,)) if isinstance(v, (int, float)) and not isinstance(v, bool)]
        if not _is_kind(value, hint) or not all(v in allowed for v in numbers):
            raise InputError(f"{f.name} = {_show(value)}: must be {_describe(hint, allowed)}")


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
        occupancy_balanced: weigh occupied and empty queries equally in the BCE (see
            :func:`~equivreg.train.occupancy_loss`); ``false`` is the plain mean over the queries.
        registration_weight: weight of the chordal loss ‖R_gtᵀ R − I‖²_F (0 in stage 1).
        consistency_weight: weight of :func:`~equivreg.train.consistency_loss`
            ``‖Q_t − Q_s R_gtᵀ‖² / ½(‖Q_s‖² + ‖Q_t‖²)`` (stages 2, 3): a direct, per-channel signal.
        conditioning_weight: weight of :func:`~equivreg.train.conditioning_loss` on both clouds'
            features (stages 2, 3): pushes ``s3 / s1`` of ``Q`` up to ``conditioning_target``.
        conditioning_target: the singular-value ratio above which the conditioning term is zero.
        turn_weight: weight of :func:`~equivreg.train.turn_loss` (stages 2, 3): the truth's feature
            residual the smallest among the source's quarter and half turns about its principal axes
            (what the features must tell apart to judge poses that fit alike).
        turn_temperature: the residual scale of that softmax.
        descriptor_weight: weight of :func:`~equivreg.train.descriptor_loss` (stage 2, with
            ``descriptors``): per-point descriptors that tell each seen source point's match among
            the target's points. With every other weight 0 the encoder is not run (nor trained).
        match_points: stages 2, 3: both clouds of a pair get the same (random) count, as ``register``
            samples them by default (``match_points``); ``false`` draws each cloud's count on its own,
            so that pairs also differ in density.
        fps: draw input points by farthest-point sampling, as ``register`` does (a density lever);
            ``false`` draws them uniformly at random, as the paper.
        crop: stage 2: each cloud of a pair is the part of a larger sample on one side of its own
            random plane, this fraction of it (1: whole clouds; the partial-overlap benchmark keeps
            0.7). Queries stay on the whole shape, so the decoder learns to complete what a view
            misses, and the registration losses see partial pairs.
    """

    steps: int = _setting(0, 0)
    batch_size: int = _setting(8, 1, MAX_BATCH_SIZE)
    points: tuple[int, int] = _setting((1024, 1024), MIN_POINTS, MAX_POINTS)
    queries: int = _setting(2048, 1, MAX_QUERIES)
    noise: float = _setting(0.01, 0)
    lr: float = _setting(1e-4, 0, open_lo=True)
    lr_min: float | None = _setting(None, 0)
    occupancy_weight: float = _setting(1.0, 0)
    occupancy_balanced: bool = False
    registration_weight: float = _setting(0.0, 0)
    consistency_weight: float = _setting(0.0, 0)
    conditioning_weight: float = _setting(0.0, 0)
    conditioning_target: float = _setting(0.25, 0, 1, open_lo=True)
    turn_weight: float = _setting(0.0, 0)
    turn_temperature: float = _setting(0.1, 0, open_lo=True)
    descriptor_weight: float = _setting(0.0, 0)
    match_points: bool = False
    fps: bool = False
    crop: float = _setting(1.0, 0.3, 1.0)  # below 0.3 a crop of 400 points is a sliver: nothing to register

    def __post_init__(self) -> None:
        _check_fields(self)
        if self.points[0] > self.points[1]:
            raise InputError(f"points = {_show(self.points)}: must be [low, high] with low <= high")
        if self.lr_min is not None and self.lr_min > self.lr:
            raise InputError(f"lr_min = {self.lr_min}: must lie in [0, lr] = [0, {self.lr}]")

    def step_bytes(self, clouds: int, preset: str) -> int:
        """Estimated activation memory of one step of this stage in ``preset`` (``clouds`` per sample)."""
        point = STEP_BYTES_PER_POINT_CHANNEL * ENCODER_PRESETS[preset].hidden
        query = STEP_BYTES_PER_QUERY_CHANNEL * DECODER_PRESETS[preset].hidden
        return self.batch_size * clouds * (self.points[1] * point + self.queries * query)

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
    val_fraction: float = _setting(0.05, 0, 1, open_hi=True)
    scans: str | None = None
    workers: int = _setting(1, 0)

    def __post_init__(self) -> None:
        _check_fields(self)
        if not self.sources:
            raise InputError("sources = []: name at least one source")


@dataclass(frozen=True)
class ValConfig:
    """Validation every ``every`` steps on ``shapes`` held-out shapes: occupancy IoU and the mean
    rotation error of independently resampled pairs (``points`` each) at random rotations."""

    every: int = _setting(500, 1)
    shapes: int = _setting(32, 1)
    points: int = _setting(1024, MIN_POINTS, MAX_POINTS)

    def __post_init__(self) -> None:
        _check_fields(self)


@dataclass(frozen=True)
class TrainConfig:
    """A whole run. ``checkpoint_every`` bounds the work lost to a kill (in steps)."""

    preset: str = "small"
    run_dir: str = "runs/small"
    init_from: str | None = None  # start a new run from these weights (a path or a shipped name)
    seed: int = _setting(0, 0, MAX_SEED)
    threads: int | None = _setting(None, 1)  # torch threads per process (default: torch's choice)
    checkpoint_every: int = _setting(100, 1)
    compile: bool = False  # torch.compile the encoder and decoder
    descriptors: bool = False  # the model has a local descriptor network (models.LocalConfig's defaults)
    data: DataConfig = field(default_factory=DataConfig)
    val: ValConfig = field(default_factory=ValConfig)
    stage1: StageConfig = field(default_factory=lambda: StageConfig(steps=1000, batch_size=16))
    stage2: StageConfig = field(
        default_factory=lambda: StageConfig(steps=1000, batch_size=8, points=(400, 1200), registration_weight=1.0)
    )
    stage3: StageConfig = field(default_factory=lambda: StageConfig(steps=0, occupancy_weight=0.0, registration_weight=1.0))

    def __post_init__(self) -> None:
        _check_fields(self)
        if self.preset not in ENCODER_PRESETS:
            raise InputError(f"preset = {self.preset!r}: choose from {', '.join(ENCODER_PRESETS)}")
        if (self.stage2.descriptor_weight or self.stage3.descriptor_weight) and not self.descriptors:
            raise InputError("descriptor_weight needs descriptors = true (a model with a local descriptor network)")
        if self.stage3.descriptor_weight:
            raise InputError("stage 3's scan pairs have no point correspondences: its descriptor_weight must be 0")
        if self.stage1.steps and self.stage1.registration_weight:
            raise InputError("stage 1 trains occupancy only: its registration_weight must be 0")
        if self.stage3.steps and self.stage3.occupancy_weight:
            raise InputError("stage 3 (real scans) has no occupancy labels: its occupancy_weight must be 0")
        for i, stage in self.stages:
            need = stage.step_bytes(clouds=1 if i == 1 else 2, preset=self.preset)
            if need > MAX_STEP_BYTES:
                raise InputError(
                    f"stage{i}: one step needs about {need / 2**30:.0f} GiB (batch_size {stage.batch_size}, points up to "
                    f"{stage.points[1]}, {stage.queries} queries, preset {self.preset!r}), over the {MAX_STEP_BYTES // 2**30} GiB "
                    "a step may take: lower batch_size, points or queries"
                )

    @property
    def stages(self) -> list[tuple[int, StageConfig]]:
        return [(i, s) for i, s in ((1, self.stage1), (2, self.stage2), (3, self.stage3)) if s.steps > 0]

    @property
    def total_steps(self) -> int:
        return sum(s.steps for _, s in self.stages)

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


_SECTIONS = {"data": DataConfig, "val": ValConfig, "stage1": StageConfig, "stage2": StageConfig, "stage3": StageConfig}


def _build(cls: type, raw: dict[Any, Any], path: Path, section: str = "") -> Any:
    """``cls`` from the settings ``raw`` of ``section`` of file ``path``; errors name the file and field."""
    fields = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(str(k) for k in set(raw) - fields)
    if unknown:
        where = f"{path} [{section}]" if section else str(path)
        raise InputError(f"{where}: unknown settings {unknown}; known: {sorted(fields)}")
    kwargs = {}
    for name, value in raw.items():
        if cls is TrainConfig and name in _SECTIONS:
            if value is None:  # an empty YAML section
                value = {}
            if not isinstance(value, dict):
                raise InputError(f"{path}: [{name}] must be a table of settings")
            base = dataclasses.asdict(getattr(TrainConfig(), name))
            value = _build(_SECTIONS[name], {**base, **value}, path, name)
        elif isinstance(value, list):
            value = tuple(value)
        kwargs[name] = value
    try:
        return cls(**kwargs)
    except InputError as exc:
        raise InputError(f"{path}: {section + '.' if section else ''}{exc}") from None


def _yaml_load(text: str) -> Any:  # noqa: ANN401
    """``yaml.safe_load``, reading ``1e-4`` as a number as TOML and YAML 1.2 do (PyYAML's YAML 1.1 wants ``1.0e-4``)."""
    import re

    try:
        import yaml
    except ImportError:
        raise InputError("YAML configs need pyyaml: pip install 'equivreg[train]' (or write the config as TOML)") from None

    class Loader(yaml.SafeLoader):
        pass

    Loader.add_implicit_resolver("tag:yaml.org,2002:float", re.compile(r"^[-+]?(?:[0-9]+(?:\.[0-9]*)?|\.[0-9]+)[eE][-+]?[0-9]+$"),
                                 list("-+0123456789."))
    return yaml.load(text, Loader=Loader)  # noqa: S506 (a SafeLoader)


def _read(path: Path) -> dict[Any, Any]:
    """The settings table of a TOML or YAML file (``.yaml``/``.yml``); :class:`InputError` if unreadable."""
    try:
        text = path.read_text(encoding="utf-8")
    except UnicodeDecodeError as exc:
        raise InputError(f"{path}: not UTF-8 text (byte {exc.object[exc.start]:#04x} at offset {exc.start})") from None
    except OSError as exc:
        raise InputError(f"{path}: cannot read ({exc.strerror})") from None
    try:
        if path.suffix.lower() in (".yaml", ".yml"):
            raw = _yaml_load(text) or {}
        else:
            raw = tomllib.loads(text)
    except InputError:
        raise
    except Exception as exc:  # tomllib.TOMLDecodeError, yaml.YAMLError
        problem, mark = getattr(exc, "problem", None), getattr(exc, "problem_mark", None)  # YAML's parts
        reason = f"{problem} at line {mark.line + 1}" if problem and mark else (str(exc).splitlines() or [type(exc).__name__])[0]
        raise InputError(f"{path}: cannot parse ({reason})") from None
    if not isinstance(raw, dict):
        raise InputError(f"{path}: expected a table of settings")
    return raw


def load_config(path_or_name: str | Path, overrides: dict[str, Any] | None = None) -> TrainConfig:
    """Read a TOML or YAML config file, or a shipped one by name (``small``, ``tiny``, ``paper-gpu``...).

    Every setting is checked here (type, finite, range): :class:`InputError` names the file and field.
    """
    path = Path(path_or_name)
    if not path.exists() and (CONFIG_DIR / f"{path_or_name}.toml").is_file():
        path = CONFIG_DIR / f"{path_or_name}.toml"
    if not path.is_file():
        shipped = ", ".join(sorted(p.stem for p in CONFIG_DIR.glob("*.toml")))
        raise InputError(f"{path}: no such config file (shipped configs: {shipped})")
    raw = _read(path)
    for key, value in (overrides or {}).items():
        raw[key] = value
    return _build(TrainConfig, raw, path)
