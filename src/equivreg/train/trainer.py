"""The training loop: stages 1 → 2 → 3, resumable checkpoints, validation, metrics, DDP.

Run state lives in ``run_dir``: ``last.pt`` (everything needed to continue: model, optimiser, step,
RNG), ``best.pt`` (best validation so far), ``metrics.csv``, TensorBoard events under ``tb/`` and
``.lock``, locked by the one ``train`` that uses the folder (a second one is refused).
Checkpoints are written atomically every ``checkpoint_every`` steps and at every stage end, so a run
killed at any moment loses at most one interval. Both files are ordinary equivreg checkpoints
(``--weights runs/x/best.pt``), loaded with ``weights_only=True``.

Under ``torchrun`` every process trains on its own shard of batches; gradients are averaged by
``DistributedDataParallel`` (gloo on CPU, NCCL on GPU); rank 0 writes checkpoints and metrics.
"""

from __future__ import annotations

import contextlib
import csv
import dataclasses
import math
import os
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.distributed as dist
from torch import nn
from tqdm import tqdm

from .._files import atomic_write, folder_lock
from ..data.datasets import ConcatShapes, ShapeDataset, ShapeSubset, open_dataset
from ..data.scans import SEVEN_SCENES_TEST_FROM
from ..data.loaders import EpochBatches, OccupancySamples, PairSamples, RandomCounts, ScanPairSamples
from ..errors import CheckpointError, InputError
from ..geometry import rotation_error_deg
from ..models import DECODER_PRESETS, ENCODER_PRESETS, EquivRegModel, LocalConfig, save_checkpoint
from ..models.model import check_finite_weights, load_weights
from .config import DataConfig, StageConfig, TrainConfig
from .losses import conditioning_loss, consistency_loss, descriptor_loss, occupancy_iou, occupancy_loss, registration_loss, turn_loss

__all__ = ["Trainer", "train"]

METRIC_FIELDS = [
    "step", "stage", "loss", "occupancy_loss", "registration_loss", "consistency_loss", "conditioning_loss", "turn_loss", "descriptor_loss", "descriptor_hits", "rotation_error_deg", "sv2_over_sv1", "sv3_over_sv1",
    "lr", "seconds_per_step", "val_iou", "val_rotation_error_deg",
]


#: Seeds the validation's held-out pairs (the same pairs at every validation and in every run).
VAL_PAIR_SEED = 54321


def open_sources(sources: Sequence[str], split: str | None) -> list[ShapeDataset]:
    """Each data source as training reads it: ``split`` where the source has splits, every shape where not."""
    return [open_dataset(src, split=_source_split(src, split)) for src in sources]


def data_split(cfg: TrainConfig) -> tuple[ShapeDataset, ShapeDataset]:
    """The training and the held-out shapes of ``cfg.data`` (the split seeded by ``cfg.seed``)."""
    parts = open_sources(cfg.data.sources, cfg.data.split)
    return _split_shapes(parts[0] if len(parts) == 1 else ConcatShapes(parts), cfg.data.val_fraction, cfg.seed)


def validation_pairs(val_shapes: ShapeDataset, cfg: TrainConfig) -> tuple[ShapeSubset, PairSamples]:
    """The validation's shapes (the first ``val.shapes`` held-out ones) and their resampled pairs."""
    shapes = ShapeSubset(val_shapes, list(range(min(cfg.val.shapes, len(val_shapes)))))
    return shapes, PairSamples(shapes, n_points=cfg.val.points, n_queries=1, noise=0.0, seed=VAL_PAIR_SEED)


@torch.no_grad()
def closed_form_errors(model: EquivRegModel, pairs: PairSamples | ScanPairSamples, device: torch.device | str = "cpu") -> np.ndarray:
    """The rotation error (°) of the paper's closed form (Kabsch of the features) on each pair ``[P]``."""
    errs = []
    for i in range(len(pairs)):
        p = {k: t.unsqueeze(0).to(device) for k, t in pairs[i].items()}
        est = model.align(model.encode(p["source_points"]), model.encode(p["target_points"]))
        errs.append(float(rotation_error_deg(est.rotation, p["rotation"].to(est.rotation.dtype))[0]))
    return np.array(errs)


class _Step(nn.Module):
    """One stage's losses as a module, so that DistributedDataParallel sees the whole forward."""

    def __init__(self, model: EquivRegModel) -> None:
        super().__init__()
        self.model = model

    def forward(self, batch: dict[str, torch.Tensor], stage: StageConfig, kind: int) -> dict[str, torch.Tensor]:
        m, out = self.model, {}
        if kind == 1:
            q = m.encode(batch["points"])
            out["occupancy_loss"] = occupancy_loss(m.occupancy_logits(batch["queries"], q), batch["occupancy"], stage.occupancy_balanced)
            out["loss"] = stage.occupancy_weight * out["occupancy_loss"]
            return out
        loss = 0.0
        if stage.descriptor_weight > 0:
            out["descriptor_loss"], out["descriptor_hits"] = _descriptor_terms(m, batch)
            loss = stage.descriptor_weight * out["descriptor_loss"]
        if not _encodes(stage):
            out["loss"] = loss
            return out
        q_s, q_t = m.encode(batch["source_points"]), m.encode(batch["target_points"])
        reg, alignment = registration_loss(q_s, q_t, batch["rotation"])
        out["registration_loss"] = reg
        loss = loss + stage.registration_weight * reg
        if stage.consistency_weight > 0:
            out["consistency_loss"] = consistency_loss(q_s, q_t, batch["rotation"])
            loss = loss + stage.consistency_weight * out["consistency_loss"]
        if stage.turn_weight > 0:
            out["turn_loss"] = turn_loss(q_s, q_t, batch["rotation"], batch["source_points"], stage.turn_temperature)
            loss = loss + stage.turn_weight * out["turn_loss"]
        if stage.conditioning_weight > 0:
            cond = 0.5 * (conditioning_loss(q_s, stage.conditioning_target) + conditioning_loss(q_t, stage.conditioning_target))
            out["conditioning_loss"] = cond
            loss = loss + stage.conditioning_weight * cond
        if stage.occupancy_weight > 0:
            occ = 0.5 * (
                occupancy_loss(m.occupancy_logits(batch["source_queries"], q_s), batch["source_occupancy"], stage.occupancy_balanced)
                + occupancy_loss(m.occupancy_logits(batch["target_queries"], q_t), batch["target_occupancy"], stage.occupancy_balanced)
            )
            out["occupancy_loss"] = occ
            loss = loss + stage.occupancy_weight * occ
        out["loss"] = loss
        with torch.no_grad():
            sv = alignment.singular_values
            out["sv2_over_sv1"] = (sv[:, 1] / sv[:, 0].clamp_min(1e-30)).mean()
            out["sv3_over_sv1"] = (sv[:, 2] / sv[:, 0].clamp_min(1e-30)).mean()
            out["rotation_error_deg"] = rotation_error_deg(alignment.rotation, batch["rotation"].to(alignment.rotation.dtype)).mean()
        return out


def _encodes(stage: StageConfig) -> bool:
    """Whether a pair stage needs the clouds' global features: a term of them has weight."""
    return any(w > 0 for w in (stage.registration_weight, stage.consistency_weight, stage.turn_weight,
                               stage.conditioning_weight, stage.occupancy_weight))


def _descriptor_terms(model: EquivRegModel, batch: dict[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor]:
    """:func:`descriptor_loss` of a pair batch: both clouds described at the source's scale (as
    ``register`` describes a pair at one scale), the source moved into the target's frame by the truth."""
    s_s, s_t = batch["source_scale"][:, None, None], batch["target_scale"][:, None, None]
    source, target = batch["source_points"], batch["target_points"] * (s_t / s_s)
    if source.shape[1] == target.shape[1]:  # one forward for both
        d_s, d_t = model.describe(torch.cat([source, target])).split(len(source))
    else:
        d_s, d_t = model.describe(source), model.describe(target)
    moved = ((source * s_s + batch["source_centroid"][:, None]) @ batch["rotation"].transpose(1, 2) - batch["target_centroid"][:, None]) / s_s
    return descriptor_loss(d_s, d_t, moved, target)


def _plain(x):
    """Tuples as lists, for comparing configs that went through a checkpoint."""
    if isinstance(x, dict):
        return {k: _plain(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_plain(v) for v in x]
    return x


def _changed_settings(old: dict[str, Any], cfg: TrainConfig, step: int) -> list[str]:
    """The settings of ``cfg`` that a run saved with config ``old`` at ``step`` cannot resume under.

    Seed and data must match. A stage that has not started yet (no batch drawn from it) may change
    freely; the stage in progress (or the last one finished) may change only its ``steps``, to no
    fewer than it has done: its batch order does not depend on its length. A stage followed by a
    started one must match exactly, or the later stages' boundaries would move.
    """
    new = cfg.to_dict()

    def differs(key: str, skip: tuple[str, ...] = ()) -> bool:
        a, b = _plain(old.get(key)), _plain(new[key])
        if not (isinstance(a, dict) and isinstance(b, dict)):
            return a != b
        fields = dataclasses.fields(DataConfig if key == "data" else StageConfig)
        defaults = {f.name: _plain(f.default) for f in fields if f.default is not dataclasses.MISSING}
        # a setting added after the run started counts as its default; worker counts may change
        return any(a.get(k, defaults.get(k)) != v for k, v in b.items() if k not in ("workers", *skip))

    changed = [k for k in ("seed", "data") if differs(k)]
    old_stages = [(i, int((old.get(f"stage{i}") or {}).get("steps", 0))) for i in (1, 2, 3)]
    begin = 0
    for i, steps in old_stages:
        key, end = f"stage{i}", begin + steps
        if steps == 0 or step <= begin:  # never started: anything goes
            pass
        elif step <= end:  # in progress, or the last one done
            if differs(key, skip=("steps",)) or new[key]["steps"] < step - begin:
                changed.append(key)
        elif differs(key):
            changed.append(key)
        begin = end
    return changed


def _source_split(source: str, split: str | None) -> str | None:
    """``split`` for sources that have splits (a prepared folder with ``<split>.lst``, ModelNet
    layouts); ``None`` (every shape) for those that have none (procedural, furniture)."""
    path = Path(source)
    if split is None or source.startswith("procedural"):
        return None
    if path.is_dir() and any(path.glob("*/pointcloud.npz")):
        return split if (path / f"{split}.lst").is_file() else None
    return split


def _split_shapes(shapes: ShapeDataset, fraction: float, seed: int) -> tuple[ShapeDataset, ShapeDataset]:
    perm = np.random.default_rng([seed, 7919]).permutation(len(shapes))
    n_val = max(1, int(round(fraction * len(shapes)))) if fraction > 0 else 0
    if n_val >= len(shapes):
        raise InputError(f"val_fraction {fraction} leaves no training shapes out of {len(shapes)}")
    # validation keeps the permutation's order, so its first shapes are a random mix of sources
    return ShapeSubset(shapes, sorted(perm[n_val:])), ShapeSubset(shapes, list(perm[:n_val]))


class Trainer:
    """Builds everything a :class:`TrainConfig` describes; :meth:`run` trains to the end (resuming)."""

    def __init__(self, cfg: TrainConfig, *, progress: bool = True) -> None:
        self.cfg = cfg
        if not cfg.stages:
            raise InputError("every stage has steps = 0: nothing to train")
        self.distributed = int(os.environ.get("WORLD_SIZE", "1")) > 1
        if torch.cuda.is_available():
            torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", 0)))  # before NCCL: barriers use it
        if self.distributed and not dist.is_initialized():
            dist.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        self.rank = dist.get_rank() if self.distributed else 0
        self.world = dist.get_world_size() if self.distributed else 1
        self.device = torch.device(f"cuda:{int(os.environ.get('LOCAL_RANK', 0))}" if torch.cuda.is_available() else "cpu")
        if cfg.threads:
            torch.set_num_threads(cfg.threads)
        self.run_dir = Path(cfg.run_dir)
        self.progress = progress and self.rank == 0

        torch.manual_seed(cfg.seed)  # identical initial weights on every rank
        self.model = EquivRegModel(ENCODER_PRESETS[cfg.preset], DECODER_PRESETS[cfg.preset], local=LocalConfig() if cfg.descriptors else None,
                                   name=cfg.preset, trained=True)
        self.model.to(self.device)
        # compile the step, not the model: the model's state_dict keeps its plain keys
        self.step_module: nn.Module = torch.compile(_Step(self.model)) if cfg.compile else _Step(self.model)
        if self.distributed:
            self.step_module = nn.parallel.DistributedDataParallel(
                self.step_module, device_ids=[self.device.index] if self.device.type == "cuda" else None, find_unused_parameters=True
            )
        self.optimizer = torch.optim.Adam(self.model.parameters(), lr=cfg.stages[0][1].lr)
        self.step = 0
        self.best: dict[str, float] = {}

        self.train_shapes, self.val_shapes = data_split(cfg)
        self.scans = None
        if any(kind == 3 for kind, _ in cfg.stages):
            if not cfg.data.scans:
                raise InputError("stage 3 needs data.scans (a 7-Scenes sequence folder)")
            from ..data.scans import SevenScenesSequence

            self.scans = SevenScenesSequence(cfg.data.scans)
            train_frames = [f for f in self.scans.frames if f < SEVEN_SCENES_TEST_FROM]
            if not train_frames:
                raise InputError(f"{cfg.data.scans}: no frames before {SEVEN_SCENES_TEST_FROM} to fine-tune on")
            self.scan_val_frames = train_frames[::5]  # validation: every 5th, never the test frames
            self.scan_train_frames = [f for f in train_frames if f not in self.scan_val_frames]

    # --- data -------------------------------------------------------------------------------------

    def _stage_start(self, kind: int) -> int:
        start = 0
        for k, s in self.cfg.stages:
            if k == kind:
                return start
            start += s.steps
        raise KeyError(kind)

    def _batches(self, kind: int, stage: StageConfig, start: int) -> Iterator[dict[str, torch.Tensor]]:
        lo, hi = stage.points
        seed = self.cfg.seed * 10 + kind
        if kind == 1:
            samples = OccupancySamples(self.train_shapes, n_points=hi, n_queries=stage.queries, noise=stage.noise, seed=seed, fps=stage.fps)
            counts = RandomCounts({"points": (lo, hi)}, seed=seed)
        elif kind == 2:
            samples = PairSamples(self.train_shapes, n_points=hi, n_queries=stage.queries, noise=stage.noise, seed=seed, fps=stage.fps,
                                  crop=stage.crop)
            counts = RandomCounts({"source_points": (lo, hi), "target_points": (lo, hi)}, seed=seed, shared=stage.match_points)
        else:
            samples = ScanPairSamples(self.scans, self.scan_train_frames, n_points=hi, noise=stage.noise, seed=seed)
            counts = RandomCounts({"source_points": (lo, hi), "target_points": (lo, hi)}, seed=seed, shared=stage.match_points)
        sampler = EpochBatches(len(samples), stage.batch_size, seed=seed, rank=self.rank, world=self.world, start=start)
        loader = torch.utils.data.DataLoader(samples, batch_sampler=sampler, num_workers=self.cfg.data.workers, collate_fn=counts)
        for batch in loader:
            yield {k: v.to(self.device) for k, v in batch.items()}

    # --- checkpoints ------------------------------------------------------------------------------

    def _save(self, name: str) -> None:
        if self.rank != 0:
            return
        save_checkpoint(
            self.model, self.run_dir / name, step=self.step, optimizer=self.optimizer.state_dict(), best=self.best,
            rng=torch.get_rng_state(), config=self.cfg.to_dict(),
        )

    def _resume(self) -> None:
        path = self.run_dir / "last.pt"
        if not path.is_file():
            if self.cfg.init_from:  # fine-tuning: weights only, a fresh optimiser and step 0
                from ..models import load_model

                source = load_model(self.cfg.init_from)
                if not source.encoder_config.same_weights(self.model.encoder_config) or source.decoder_config != self.model.decoder_config:
                    raise CheckpointError(f"init_from {self.cfg.init_from!r}: its architecture is not preset {self.cfg.preset!r}'s")
                if source.local_config is not None and source.local_config != self.model.local_config:
                    raise CheckpointError(f"init_from {self.cfg.init_from!r}: its local descriptor network is not this run's")
                # a source without a descriptor network gives the encoder and decoder; this run's stays as seeded
                state = {k: v for k, v in source.state_dict().items() if self.model.local is not None or not k.startswith("local.")}
                self.model.load_state_dict(state, strict=source.local_config is not None or self.model.local is None)
            return
        try:
            payload = torch.load(path, map_location=self.device, weights_only=True)
        except Exception as exc:  # corrupt, truncated or foreign file
            raise CheckpointError(f"{path}: cannot resume from it ({type(exc).__name__}); move it away to start over") from None
        old = payload.get("config", {}) if isinstance(payload, dict) else {}
        if old.get("preset") != self.cfg.preset:
            raise CheckpointError(f"{path}: a run of preset {old.get('preset')!r}, not {self.cfg.preset!r}: use another run_dir")
        changed = _changed_settings(old, self.cfg, int(payload.get("step", 0)) if isinstance(payload, dict) else 0)
        if changed:  # batch order and stage boundaries would shift under the resumed weights
            raise CheckpointError(f"{path}: the run was started with other {', '.join(changed)} settings: use another run_dir")
        try:
            load_weights(self.model, payload["state_dict"], path)  # one line that says what differs
            check_finite_weights(self.model, path)
            self.optimizer.load_state_dict(payload["optimizer"])
            self.step, self.best = int(payload["step"]), dict(payload.get("best", {}))
            torch.set_rng_state(payload["rng"].cpu())
        except (KeyError, RuntimeError, ValueError) as exc:
            raise CheckpointError(f"{path}: cannot resume ({str(exc).splitlines()[0]}); move it away to start over") from None

    # --- logging ----------------------------------------------------------------------------------

    def _open_metrics(self):
        """``metrics.csv`` for appending, cut back (atomically) to the rows of the steps done."""
        path = self.run_dir / "metrics.csv"
        rows = []
        if path.is_file():  # drop what came after the checkpoint we resume from, and stray lines
            with open(path, newline="") as f:
                rows = [r for r in csv.DictReader(f) if (r.get("step") or "").isdigit() and int(r["step"]) <= self.step]
        with atomic_write(path, newline="") as out:
            rewrite = csv.DictWriter(out, fieldnames=METRIC_FIELDS, extrasaction="ignore")
            rewrite.writeheader()
            rewrite.writerows(rows)
        f = open(path, "a", newline="")  # one line per step from here: appends
        return f, csv.DictWriter(f, fieldnames=METRIC_FIELDS, extrasaction="ignore")

    def _tensorboard(self):
        try:
            from torch.utils.tensorboard import SummaryWriter
        except ImportError:  # tensorboard not installed: CSV only
            return None
        return SummaryWriter(str(self.run_dir / "tb"), purge_step=self.step)

    # --- validation -------------------------------------------------------------------------------

    @torch.no_grad()
    def validate(self, kind: int = 1) -> dict[str, float]:
        """Occupancy IoU and the mean rotation error of resampled pairs on held-out shapes; in stage 3
        the rotation error of resampled pairs of held-out 7-Scenes frames."""
        if kind == 3:
            return self._validate_scans()
        if len(self.val_shapes) == 0:
            return {}
        shapes, pairs = validation_pairs(self.val_shapes, self.cfg)
        self.model.eval()
        ious = []
        occ = OccupancySamples(shapes, n_points=self.cfg.val.points, n_queries=2048, noise=0.0, seed=12345)
        for i in range(len(shapes)):
            s = {k: t.unsqueeze(0).to(self.device) for k, t in occ[i].items()}
            q = self.model.encode(s["points"])
            ious.append(float(occupancy_iou(self.model.occupancy_logits(s["queries"], q), s["occupancy"])[0]))
        errs = closed_form_errors(self.model, pairs, self.device)
        self.model.train()
        return {"val_iou": float(np.mean(ious)), "val_rotation_error_deg": float(np.mean(errs))}

    # --- the loop ---------------------------------------------------------------------------------

    def run(self) -> dict[str, Any]:
        """Train (resuming from ``run_dir/last.pt`` if there is one) to the last step.

        Rank 0 holds ``run_dir``'s lock throughout: a second ``train`` on the folder is refused.
        """
        try:
            self.run_dir.mkdir(parents=True, exist_ok=True)
        except OSError as exc:  # a file in the way, no permission
            why = "it is a file" if self.run_dir.is_file() else exc.strerror
            raise InputError(f"{self.run_dir}: cannot use it as the run folder ({why})") from None
        with folder_lock(self.run_dir, "equivreg train") if self.rank == 0 else contextlib.nullcontext():
            self._resume()
            return self._train()

    def _train(self) -> dict[str, Any]:
        """The loop from ``self.step`` (resumed) to the last step; rank 0 logs metrics."""
        total = self.cfg.total_steps
        metrics_file = writer = tb = None
        if self.rank == 0:
            metrics_file, writer = self._open_metrics()
            tb = self._tensorboard()
        bar = tqdm(total=total, initial=self.step, desc="train", unit="step", disable=None if self.progress else True)
        self.model.train()
        last: dict[str, float] = {}
        try:
            for kind, stage in self.cfg.stages:
                begin = self._stage_start(kind)
                if self.step >= begin + stage.steps:
                    continue
                batches = self._batches(kind, stage, start=self.step - begin)
                while self.step < begin + stage.steps:
                    t0 = time.perf_counter()
                    lr = stage.learning_rate(self.step - begin)
                    for group in self.optimizer.param_groups:
                        group["lr"] = lr
                    batch = next(batches)
                    out = self.step_module(batch, stage, kind)
                    self.optimizer.zero_grad(set_to_none=True)
                    out["loss"].backward()
                    self.optimizer.step()
                    self.step += 1
                    last = {k: float(v.detach()) for k, v in out.items()}
                    bad = torch.tensor(0.0 if math.isfinite(last["loss"]) else 1.0, device=self.device)
                    if self.distributed:
                        dist.all_reduce(bad)  # every rank stops together
                    if bad > 0:
                        raise RuntimeError(f"loss is not finite at step {self.step} (on some rank): lower the learning rate")
                    row = {"step": self.step, "stage": kind, "lr": lr, "seconds_per_step": time.perf_counter() - t0, **last}
                    if self.step % self.cfg.val.every == 0 or self.step == begin + stage.steps:
                        row.update(self._validate_and_keep_best(kind))
                    if self.rank == 0:
                        writer.writerow({k: row.get(k, "") for k in METRIC_FIELDS})
                        metrics_file.flush()
                        if tb is not None:
                            for k, val in row.items():
                                if k not in ("step", "stage"):
                                    tb.add_scalar(k, val, self.step)
                    bar.set_postfix({k: f"{last[k]:.4g}" for k in ("loss", "rotation_error_deg") if k in last}, refresh=False)
                    bar.update()
                    if self.step % self.cfg.checkpoint_every == 0 or self.step == begin + stage.steps:
                        self._save("last.pt")
        finally:
            bar.close()
            if metrics_file is not None:
                metrics_file.close()
            if tb is not None:
                tb.close()
        return {"step": self.step, "last": last, "best": self.best}

    @torch.no_grad()
    def _validate_scans(self) -> dict[str, float]:
        self.model.eval()
        pairs = ScanPairSamples(self.scans, self.scan_val_frames, n_points=self.cfg.val.points, seed=VAL_PAIR_SEED)
        errs = closed_form_errors(self.model, pairs, self.device)
        self.model.train()
        return {"val_rotation_error_deg": float(np.mean(errs))}

    def _validate_and_keep_best(self, kind: int) -> dict[str, float]:
        result = self.validate(kind) if self.rank == 0 else {}
        if self.distributed:
            dist.barrier(device_ids=[self.device.index] if self.device.type == "cuda" else None)
        if not result:
            return {}
        # stage 1 is judged by IoU; from stage 2 on, by the rotation error of resampled pairs
        key, better = ("val_iou", max) if kind == 1 else ("val_rotation_error_deg", min)
        score = result[key]
        if key not in self.best or better(score, self.best[key]) == score:
            self.best = {"stage": kind, "step": self.step, key: score}
            self._save("best.pt")
            self._save("last.pt")  # so that a resumed run knows this best
        return result


def train(cfg: TrainConfig, *, progress: bool = True) -> dict[str, Any]:
    """Run :class:`Trainer` on ``cfg``; under torchrun, tears the process group down at the end."""
    try:
        return Trainer(cfg, progress=progress).run()
    finally:
        if dist.is_initialized():
            dist.destroy_process_group()
