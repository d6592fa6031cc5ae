"""Seconds per training step per preset (stage 1 and stage 2), and the fraction of a plain matmul's
GFLOP/s that the step reaches.

    .venv/bin/python benchmarks/bench_train.py [--presets tiny,small] [--batch1 16] [--batch2 8]
                                                [--points 1024] [--queries 2048] [--repeats 3] [--compile] [--bf16] [--smoke]

Stage 1: ``batch1`` clouds of ``points`` points + ``queries`` occupancy queries each (the paper: 24 ×
1024 + 2048). Stage 2: ``batch2`` pairs of 800 points (the mean of U[400, 1200]) with occupancy and
registration losses. A step is forward + backward + Adam. FLOPs are counted by FlopCounterMode
(matmuls only); the reference is a 2048² float32 matmul in the same run. Medians of ``--repeats``.
``--bf16``: the forward under ``torch.autocast`` to bfloat16 (training only; inference stays float32/64).
"""

from __future__ import annotations

import argparse
import json

import torch
from torch.utils.flop_counter import FlopCounterMode

from bench_encoder import matmul_gflops, median_seconds  # same folder: one timing method for both

from equivreg.cli import tune_allocator
from equivreg.geometry import uniform_rotation
from equivreg.models import DECODER_PRESETS, ENCODER_PRESETS, EquivRegModel
from equivreg.train.config import StageConfig
from equivreg.train.trainer import _Step


def batch(kind: int, b: int, n: int, q: int) -> dict[str, torch.Tensor]:
    if kind == 1:
        return {"points": torch.randn(b, n, 3) * 0.5, "queries": torch.rand(b, q, 3) - 0.5, "occupancy": (torch.rand(b, q) > 0.7).float()}
    out = {"rotation": uniform_rotation(b, dtype=torch.float32)}
    for side in ("source", "target"):
        out |= {f"{side}_points": torch.randn(b, n, 3) * 0.5, f"{side}_queries": torch.rand(b, q, 3) - 0.5,
                f"{side}_occupancy": (torch.rand(b, q) > 0.7).float()}
    return out


def bench(preset: str, kind: int, data: dict, repeats: int, compile_: bool, bf16: bool = False) -> tuple[float, float]:
    torch.manual_seed(0)
    model = EquivRegModel(ENCODER_PRESETS[preset], DECODER_PRESETS[preset]).train()
    if compile_:
        model.encoder, model.decoder = torch.compile(model.encoder), torch.compile(model.decoder)
    step = _Step(model)
    stage = StageConfig(steps=1, registration_weight=0.0 if kind == 1 else 1.0)
    opt = torch.optim.Adam(model.parameters(), lr=1e-4)

    def one():
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = step(data, stage, kind)
        opt.zero_grad()
        out["loss"].backward()
        opt.step()

    one()  # warm-up (and compilation)
    counter = FlopCounterMode(display=False)
    with counter:
        one()
    return median_seconds(one, repeats), counter.get_total_flops()


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--presets", default="tiny,small")
    p.add_argument("--batch1", type=int, default=16)
    p.add_argument("--batch2", type=int, default=8)
    p.add_argument("--points", type=int, default=1024)
    p.add_argument("--queries", type=int, default=2048)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--compile", action="store_true")
    p.add_argument("--bf16", action="store_true", help="autocast the forward to bfloat16")
    p.add_argument("--smoke", action="store_true")
    p.add_argument("--json")
    args = p.parse_args()
    if args.smoke:
        args.presets, args.batch1, args.batch2, args.points, args.queries, args.repeats = "tiny", 2, 1, 128, 128, 1
    tune_allocator()
    ref = matmul_gflops(torch.float32, args.repeats)
    rows = []
    for preset in args.presets.split(","):
        for kind, b, n in ((1, args.batch1, args.points), (2, args.batch2, max(64, int(args.points * 800 / 1024)))):
            sec, flops = bench(preset, kind, batch(kind, b, n, args.queries), args.repeats, args.compile, args.bf16)
            rows.append({"preset": preset, "stage": kind, "batch": b, "points": n, "seconds_per_step": sec,
                         "gflops": flops / sec / 1e9, "fraction_of_matmul": flops / sec / 1e9 / ref})
    print(f"training step (forward + backward + Adam), {torch.get_num_threads()} threads, compile={args.compile}, bf16={args.bf16}; "
          f"plain float32 matmul {ref:.0f} GFLOP/s")
    print("| preset | stage | batch x points | s/step | GFLOP/s | of matmul |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['preset']} | {r['stage']} | {r['batch']} x {r['points']} | {r['seconds_per_step']:.2f} | {r['gflops']:.1f} | {r['fraction_of_matmul']:.0%} |")
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"matmul_gflops": ref, "compile": args.compile, "bf16": args.bf16, "results": rows}, f, indent=2)


if __name__ == "__main__":
    main()
