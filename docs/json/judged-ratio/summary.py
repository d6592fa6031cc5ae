"""``JUDGED_RATIO`` and the judged steps as one polish (session 17) against ``../judged-steps/`` (the code before,
the same pairs; the side runs ``every-pose-*`` and ``ratio-1.5-*``: ``run.sh``): per suite, the default (``equivreg``; ``--refine icp`` does not take these steps), over every
max angle (pairs weighted): mean / recall@5° (3DMatch: and registration recall) / the flag's catches / false
flags / seconds a pair.

    .venv/bin/python docs/json/judged-ratio/summary.py [DIR]     (DIR: a new run's JSON; default: this folder)
"""

import json
import sys
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
KEYS = ("mean_deg", "recall_5deg", "registration_recall", "flag_catches", "flag_false", "seconds_per_pair")


def summary(path: Path, method: str = "equivreg") -> dict[str, float]:
    rs = [r for r in json.loads(path.read_text())["results"] if r["method"] == method]
    return {k: float(np.average([r[k] for r in rs], weights=[r["n"] for r in rs])) for k in KEYS if all(r.get(k) is not None for r in rs)}


def cell(s: dict[str, float]) -> str:
    rr = f" RR {s['registration_recall']:.3f}" if "registration_recall" in s else ""
    return (f"{s['mean_deg']:.2f} / {s['recall_5deg']:.3f}{rr} / {s.get('flag_catches', np.nan):.2f} / "
            f"{s.get('flag_false', np.nan):.2f} / {s['seconds_per_pair']:.2f} s")


def main() -> None:
    new_dir = Path(sys.argv[1]) if len(sys.argv) > 1 else HERE
    runs = {"before": HERE / "../judged-steps", "one polish (every pose)": HERE / "every-pose-",
            "ratio 1.5": HERE / "ratio-1.5-", "JUDGED_RATIO 2": new_dir}
    print("| suite | " + " | ".join(runs) + " |\n" + "|---" * (len(runs) + 1) + "|")
    for suite in ("modelnet-partial", "virtual-views", "scan-to-model", "3dmatch"):
        paths = [p / f"{suite}.json" if p.is_dir() else Path(f"{p}{suite}.json") for p in runs.values()]
        print(f"| {suite} | " + " | ".join(cell(summary(p)) if p.exists() else "" for p in paths) + " |")


if __name__ == "__main__":
    main()
