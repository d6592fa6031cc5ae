"""``PRUNE_POINTS`` (session 15) against the code before it, from the benchmark JSON.

    .venv/bin/python docs/json/prune-points/summary.py

Per suite and method, over every max angle (pairs weighted): mean and median error, recall@5°,
registration recall (3DMatch), the flag's catches / false flags. ``before``: the whole-object suites'
``base-*.json`` (``run.sh`` with ``BASE``), the partial suites' ``../judge-ab2/`` runs (the same pairs;
``m25-*``: flags at the shipped ``JUDGE_MARGIN``). Seconds a pair are left out: the runs shared the
machine with a training job.
"""

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
KEYS = ("mean_deg", "median_deg", "recall_5deg", "registration_recall", "flag_catches", "flag_false")
BEFORE = {"modelnet-noise": HERE / "base-modelnet-noise.json", "modelnet-density": HERE / "base-modelnet-density.json",
          "modelnet-resample": HERE / "base-modelnet-resample.json", "3dmatch": HERE / "../judge-ab2/m25-3dmatch.json",
          "modelnet-partial": HERE / "../judge-ab2/m25-modelnet-partial.json", "virtual-views": HERE / "../judge-ab2/m25-virtual-views.json",
          "scan-to-model": HERE / "../judge-ab2/m25-scan-to-model.json", "7scenes-partial": HERE / "../judge-ab2/7scenes-partial.json"}


def summary(path: Path) -> dict[str, dict[str, float]]:
    rows: dict[str, list[dict]] = {}
    for r in json.loads(path.read_text())["results"]:
        rows.setdefault(r["method"], []).append(r)
    return {method: {k: float(np.average([r[k] for r in rs], weights=[r["n"] for r in rs])) for k in KEYS
                     if all(r.get(k) is not None for r in rs)} for method, rs in rows.items()}


def main() -> None:
    print("| suite | method | before: mean / median / recall@5° (RR) | PRUNE_POINTS 256 |")
    print("|---|---|---|---|")
    for suite, before in BEFORE.items():
        old, new = summary(before.resolve()), summary(HERE / f"{suite}.json")
        for method in new:
            cells = []
            for s in (old[method], new[method]):
                rr = f" (RR {s['registration_recall']:.3f})" if "registration_recall" in s else ""
                cells.append(f"{s['mean_deg']:.2f} / {s['median_deg']:.2f} / {s['recall_5deg']:.3f}{rr}")
            print(f"| {suite} | {method} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
