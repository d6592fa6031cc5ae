"""Encoder speed per preset: ms per 1024-point cloud, clouds/s batched, and GFLOP/s against a plain matmul.

    .venv/bin/python benchmarks/bench_encoder.py [--presets tiny,small,paper] [--points 1024] [--batch 8]
                                                  [--repeats 5] [--dtype float32] [--devices cpu,cuda]
                                                  [--json OUT] [--smoke]

FLOPs are counted by torch's FlopCounterMode (matmuls only: element-wise work is not counted, so the
fraction is a lower bound of the machine's use). The reference is the median GFLOP/s of a square
float32 matmul measured in the same run; all times are medians of ``--repeats`` runs. ``--devices``: one
table per device, the same clouds (on a GPU machine ``cpu,cuda`` times the stage ``--device cuda`` moves —
the encoder — against the CPU in one run; the rest of registration runs on the CPU either way).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
import warnings

import torch
from torch.utils.flop_counter import FlopCounterMode

from equivreg.cli import tune_allocator
from equivreg.models import UntrainedModelWarning, load_model


def median_seconds(fn, repeats: int, device: torch.device) -> float:
    def timed() -> float:
        t = time.perf_counter()
        fn()
        if device.type == "cuda":
            torch.cuda.synchronize(device)  # kernels run asynchronously
        return time.perf_counter() - t

    timed()  # warm-up
    return statistics.median(timed() for _ in range(repeats))


def matmul_gflops(dtype: torch.dtype, repeats: int, device: torch.device, size: int = 2048) -> float:
    a, b = (torch.randn(size, size, dtype=dtype, device=device) for _ in range(2))
    return 2 * size**3 / median_seconds(lambda: a @ b, repeats, device) / 1e9


def bench_preset(name: str, points: int, batch: int, repeats: int, dtype: torch.dtype, device: torch.device) -> dict:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UntrainedModelWarning)
        model = load_model(f"init:{name}").to(device=device, dtype=dtype)
    generator = torch.Generator().manual_seed(0)  # the same clouds on every device
    one, many = (torch.randn(b, points, 3, dtype=dtype, generator=generator).to(device) for b in (1, batch))
    with torch.no_grad():
        counter = FlopCounterMode(display=False)
        with counter:
            model.encode(one)
        flops = counter.get_total_flops()
        t_one = median_seconds(lambda: model.encode(one), repeats, device)
        t_many = median_seconds(lambda: model.encode(many), repeats, device)
    return {
        "preset": name,
        "device": str(device),
        "hidden": model.encoder_config.hidden,
        "c_dim": model.encoder_config.c_dim,
        "params_M": sum(p.numel() for p in model.parameters()) / 1e6,
        "gflop_per_cloud": flops / 1e9,
        "ms_per_cloud": t_one * 1e3,
        "clouds_per_s_batched": batch / t_many,
        "gflops_batched": flops * batch / t_many / 1e9,
    }


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--presets", default="tiny,small,paper")
    p.add_argument("--points", type=int, default=1024)
    p.add_argument("--batch", type=int, default=8)
    p.add_argument("--repeats", type=int, default=5)
    p.add_argument("--dtype", choices=("float32", "float64"), default="float32")
    p.add_argument("--devices", default="cpu", help="comma-separated torch devices, one table each (e.g. cpu,cuda)")
    p.add_argument("--json", help="also write the results here")
    p.add_argument("--smoke", action="store_true", help="tiny run that only checks the script works")
    args = p.parse_args()
    if args.smoke:
        args.presets, args.points, args.batch, args.repeats = "tiny", 128, 2, 1
    devices = [torch.device(d) for d in args.devices.split(",")]
    if any(d.type == "cuda" for d in devices) and not torch.cuda.is_available():
        sys.exit("bench_encoder: --devices names cuda, but torch sees no CUDA device here")
    tune_allocator()
    dtype = getattr(torch, args.dtype)
    tables = [_table(args, dtype, device) for device in devices]
    if args.json:
        with open(args.json, "w") as f:
            json.dump({"dtype": args.dtype, "points": args.points, "batch": args.batch, "devices": tables}, f, indent=2)


def _table(args: argparse.Namespace, dtype: torch.dtype, device: torch.device) -> dict:
    """Every preset on one device, printed as a table."""
    ref = matmul_gflops(dtype, args.repeats, device, size=256 if args.smoke else 2048)
    rows = [bench_preset(n, args.points, args.batch, args.repeats, dtype, device) for n in args.presets.split(",")]
    for r in rows:
        r["fraction_of_matmul"] = r["gflops_batched"] / ref
    where = torch.cuda.get_device_name(device) if device.type == "cuda" else f"{torch.get_num_threads()} threads, {platform.processor() or platform.machine()}"
    print(f"encoder speed on {device} ({where}), {args.points} points, {args.dtype}, batch {args.batch}; plain {args.dtype} matmul: {ref:.1f} GFLOP/s")
    print("| preset | H | C | params (M) | GFLOP/cloud | ms/cloud (1) | clouds/s (batched) | GFLOP/s | of matmul |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['preset']} | {r['hidden']} | {r['c_dim']} | {r['params_M']:.2f} | {r['gflop_per_cloud']:.2f} | "
            f"{r['ms_per_cloud']:.1f} | {r['clouds_per_s_batched']:.1f} | {r['gflops_batched']:.1f} | "
            f"{r['fraction_of_matmul']:.0%} |"
        )
    return {"device": str(device), "name": where, "matmul_gflops": ref, "results": rows}


if __name__ == "__main__":
    main()
