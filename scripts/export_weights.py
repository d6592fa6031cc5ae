"""Turn a training run into shipped weights: ``src/equivreg/weights/<name>.pt`` + ``<name>.md``.

    .venv/bin/python scripts/export_weights.py RUN_DIR NAME [--checkpoint best.pt] [--command "..."]

The weights file is the run's checkpoint without optimiser and RNG state (model + configs + the
run's config and step); the model card is generated from the run: data, the exact command, hours
of training (sum of the logged step times), machine, and the last validation metrics. Evaluation
tables are added to the card by the benchmark when they exist.
"""

from __future__ import annotations

import argparse
import csv
import json
import platform
from datetime import date
from pathlib import Path

import torch

from equivreg.models import WEIGHTS_DIR, load_checkpoint, save_checkpoint


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("run_dir", type=Path)
    p.add_argument("name")
    p.add_argument("--checkpoint", default="best.pt")
    p.add_argument("--command", required=True, help="the exact command that made the run (for the card)")
    args = p.parse_args()

    src = args.run_dir / args.checkpoint
    payload = torch.load(src, weights_only=True)
    model = load_checkpoint(src)
    model.name, model.trained = args.name, True
    config = payload.get("config", {})
    save_checkpoint(model, WEIGHTS_DIR / f"{args.name}.pt", step=payload.get("step"), config=config)

    rows = list(csv.DictReader(open(args.run_dir / "metrics.csv")))
    hours = sum(float(r["seconds_per_step"]) for r in rows) / 3600
    at_step = [r for r in rows if int(r["step"]) == int(payload.get("step", -1))]
    last_val = at_step[0] if at_step else {}
    size_mb = (WEIGHTS_DIR / f"{args.name}.pt").stat().st_size / 1e6
    card = f"""# equivreg weights `{args.name}`

- **Model**: preset `{config.get('preset')}` — encoder {model.encoder_config.to_dict()}, decoder {None if model.decoder is None else model.decoder_config.to_dict()}; {size_mb:.1f} MB.
- **Data**: {json.dumps(config.get('data', {}))}
- **Command**: `{args.command}`
- **Training**: {payload.get('step')} steps ({', '.join(f"stage {k[-1]}: {v['steps']}" for k, v in config.items() if k.startswith('stage') and v['steps'])}), {hours:.2f} hours of optimiser steps (validation and checkpoints not counted), on {platform.machine()} with {torch.get_num_threads()} CPU threads (exported {date.today()}).
- **Validation at the exported step** (held-out shapes): occupancy IoU {last_val.get('val_iou', 'n/a')}, mean rotation error of resampled pairs {last_val.get('val_rotation_error_deg', 'n/a')}°.
- Exported with `python scripts/export_weights.py {args.run_dir} {args.name} --checkpoint {args.checkpoint}`.
"""
    (WEIGHTS_DIR / f"{args.name}.md").write_text(card)
    print(card)


if __name__ == "__main__":
    main()
