"""The judge's second version against its first and the fit alone, from the benchmark JSON (session 14).

    .venv/bin/python docs/json/judge-ab2/summary.py

Per suite and method, over every max angle (pairs weighted): mean error, recall@5°, registration recall
(3DMatch), the flag's catches / false flags and seconds a pair. ``fit``: ``equivreg(fit)`` of session 13's
first run (the judge off); ``judge 1``: session 13's shipped constants (``../judge-ab/v3-*.json``);
``judge 2``: this session's judge (``run.sh``), flags at ``JUDGE_MARGIN`` 2.5 (``m25-*.json``, the same
estimates).
"""

import json
from pathlib import Path

import numpy as np

HERE = Path(__file__).parent
KEYS = ("mean_deg", "recall_5deg", "registration_recall", "flag_catches", "flag_false", "seconds_per_pair")


def summary(path: Path) -> dict[str, dict[str, float]]:
    rows: dict[str, list[dict]] = {}
    for r in json.loads(path.read_text())["results"]:
        rows.setdefault(r["method"], []).append(r)
    out = {}
    for method, rs in rows.items():
        w = np.array([r["n"] for r in rs], dtype=float)
        out[method] = {k: float(np.average([r[k] for r in rs], weights=w)) for k in KEYS if all(r.get(k) is not None for r in rs)}
    return out


def main() -> None:
    for suite in ("modelnet-partial", "virtual-views", "scan-to-model", "3dmatch"):
        first, second = summary(HERE.parent / "judge-ab" / f"{suite}.json"), summary(HERE / f"{suite}.json")
        flags = summary(HERE / f"m25-{suite}.json")
        judge1 = summary(HERE.parent / "judge-ab" / f"v3-{suite}.json")
        for method in ("equivreg", "equivreg+icp"):
            for label, row in (("fit", first[f"{method}(fit)"]),
                               ("judge 1", judge1[method]), ("judge 2", {**second[method], **{k: flags[method][k] for k in ("flag_catches", "flag_false")}})):
                print(f"{suite:17s} {method:13s} {label:8s} " + "  ".join(f"{k}={v:.3f}" for k, v in row.items()))


if __name__ == "__main__":
    main()
