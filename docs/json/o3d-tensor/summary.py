"""Open3D's tensor API for normals and FPFH (session 15) against the commit before (../prune-points/), from
the benchmark JSON: per suite and method, over every max angle, mean / median error, recall@5° and 3DMatch's
registration recall.

    .venv/bin/python docs/json/o3d-tensor/summary.py
"""

import importlib.util
from pathlib import Path

HERE = Path(__file__).parent
_spec = importlib.util.spec_from_file_location("prune_summary", HERE / "../prune-points/summary.py")
prune = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(prune)


def main() -> None:
    print("| suite | method | before | tensor API |")
    print("|---|---|---|---|")
    for suite in prune.BEFORE:
        old, new = prune.summary(HERE / f"../prune-points/{suite}.json"), prune.summary(HERE / f"{suite}.json")
        for method in new:
            cells = [f"{s['mean_deg']:.2f} / {s['median_deg']:.2f} / {s['recall_5deg']:.3f}"
                     + (f" (RR {s['registration_recall']:.3f})" if "registration_recall" in s else "") for s in (old[method], new[method])]
            print(f"| {suite} | {method} | {cells[0]} | {cells[1]} |")


if __name__ == "__main__":
    main()
