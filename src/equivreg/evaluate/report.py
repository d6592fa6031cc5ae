"""Benchmark output: paper-style tables (rows methods, columns max angle), JSON, plots, the results page."""

from __future__ import annotations

import json
import platform
from collections import defaultdict
from datetime import date
from pathlib import Path
from typing import Any

import numpy as np
import torch

from .._files import atomic_path, atomic_write_text
from .metrics import CHAMFER_RECALL, RMSE_RECALL_M

__all__ = ["QUOTED", "format_suite", "format_speed", "format_quoted", "write_json", "plot_suite", "results_page"]

#: Published numbers of the paper (mean rotation error in degrees, max angle 0, 30, ..., 180), QUOTED:
#: these methods have no usable weights here, so they did not run on our pairs.
QUOTED: dict[str, dict[str, list[float]]] = {
    "modelnet-copies": {
        "PCRNet": [7.08, 9.50, 27.38, 68.22, 109.61, 129.29, 133.49],
        "FMR": [0.00, 0.45, 5.29, 21.95, 42.26, 66.39, 79.43],
        "RPM-Net": [0.26, 0.27, 0.42, 1.57, 2.85, 3.42, 4.02],
        "DeepGMR": [0.02] * 7,
        "paper (equivreg)": [0.02] * 7,
    },
    "modelnet-noise": {
        "PCRNet": [7.21, 9.30, 27.40, 69.96, 108.43, 125.55, 132.40],
        "FMR": [1.56, 2.01, 5.78, 19.95, 45.73, 67.65, 82.05],
        "RPM-Net": [0.22, 0.24, 3.14, 23.14, 52.20, 84.31, 109.59],
        "DeepGMR": [1.73, 1.74, 1.76, 1.77, 1.75, 1.74, 1.74],
        "paper (equivreg)": [2.84, 2.95, 2.79, 3.58, 3.39, 3.40, 3.26],
    },
    "modelnet-density": {
        "PCRNet": [7.37, 9.70, 27.04, 65.95, 109.22, 126.43, 130.37],
        "FMR": [1.95, 2.71, 6.91, 23.75, 45.14, 66.97, 81.56],
        "RPM-Net": [0.48, 0.52, 3.53, 23.60, 52.70, 84.07, 109.62],
        "DeepGMR": [19.60, 19.50, 19.67, 19.98, 19.33, 19.24, 19.74],
        "paper (equivreg)": [16.16, 15.20, 16.59, 15.74, 16.93, 17.16, 16.50],
    },
    "7scenes-resample": {
        "FMR": [1.591, 1.605, 6.614, 19.829, 39.496, 68.463, 84.597],
        "paper (equivreg)": [4.701, 4.319, 4.932, 6.070, 5.474, 5.189, 5.388],
    },
    "7scenes-partial": {
        "FMR": [38.81, 42.42, 48.59, 62.43, 80.90, 80.28, 101.60],
        "paper (equivreg)": [25.12, 24.04, 23.67, 24.25, 25.31, 24.32, 24.50],
    },
}
QUOTED_ABLATION = {"k-nearest neighbours": [0.02, 3.26, 16.50], "random sampling in a ball": [3.35, 4.84, 13.23]}


def _cell(x: float) -> str:
    return f"{x:.2e}" if 0 < x < 0.01 else f"{x:.2f}"


def _table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines)


def _recall(x: float | None) -> str:
    return "n/a" if x is None else f"{x:.2f}"


#: The 3DMatch columns (records with ``registration_recall``): header and cell of a record.
_REGISTRATION_COLUMNS = (
    ("registration recall", lambda r: _recall(r["registration_recall"])),
    ("RE<15° & TE<30cm", lambda r: _recall(r["recall_re15_te30"])),
    ("median RMSE (m)", lambda r: f"{np.median(r['rmse']):.3g}"),
    ("median TE (m)", lambda r: f"{r['median_te_m']:.3g}" if "median_te_m" in r else "–"),
)


def _flag_cell(rec: dict[str, Any]) -> str:
    return " / ".join("–" if rec.get(k) is None else f"{rec[k]:.2f}" for k in ("flag_catches", "flag_false"))


def _conditions(res: dict[str, Any]) -> list[str]:
    """The suite's conditions in natural order (gap-1, gap-10, gap-25, gap-45)."""
    import re

    return sorted({r["condition"] for r in res["results"]},
                  key=lambda c: [int(t) if t.isdigit() else t for t in re.split(r"(\d+)", str(c))])


def format_suite(res: dict[str, Any]) -> str:
    """Markdown tables: mean error (rows methods, columns max angle or condition), on 3DMatch also the
    registration recall per column, then median, recalls, Chamfer and its recall, translation error
    (and 3DMatch's columns) and time at the largest column, then per class."""
    ablation = res["suite"] == "ablation-neighbours"
    conditions = _conditions(res)
    if not ablation and len(conditions) > 1:  # e.g. 7scenes-partial's frame gaps: one set of tables each
        return "\n\n".join(format_suite({**res, "suite": f"{res['suite']} ({c})", "per_class": {},
                                          "results": [r for r in res["results"] if r["condition"] == c]}) for c in conditions)
    by_method: dict[str, dict[Any, dict]] = defaultdict(dict)
    for r in res["results"]:
        by_method[r["method"]][r["condition"] if ablation else r["max_angle"]] = r
    cols = sorted({c for m in by_method.values() for c in m}, key=lambda c: (str(c) if ablation else float(c)))
    title = f"**{res['suite']}** — {res['dataset']}: mean rotation error (°) after registration"
    head = ["method", *(str(c) if ablation else f"{c:g}" for c in cols)]
    main = _table(head, [[m, *(_cell(v[c]["mean_deg"]) if c in v else "" for c in cols)] for m, v in by_method.items()])
    last = cols[-1]
    registration = all("registration_recall" in r for r in res["results"])
    extra = _REGISTRATION_COLUMNS if registration else ()
    detail_head = ["method", "median (°)", "recall 1°", "recall 5°", "recall 10°", "Chamfer", "recall Chamfer", "translation err.",
                   *(h for h, _ in extra), "s/pair", "pairs"]
    detail = _table(detail_head, [
        [m, _cell(v[last]["median_deg"]), f"{v[last]['recall_1deg']:.2f}", f"{v[last]['recall_5deg']:.2f}", f"{v[last]['recall_10deg']:.2f}",
         f"{v[last]['chamfer']:.2e}", f"{v[last]['recall_chamfer']:.2f}", f"{v[last]['translation_err']:.3g}", *(f(v[last]) for _, f in extra),
         f"{v[last]['seconds_per_pair']:.4f}", str(v[last]["n"])]
        for m, v in by_method.items() if last in v
    ])
    parts = [title, "", main, ""]
    if registration:
        recalls = _table(head, [[m, *(_recall(v[c]["registration_recall"]) if c in v else "" for c in cols)] for m, v in by_method.items()])
        parts += [f"Registration recall (3DMatch: RMSE of the ground-truth correspondences ≤ {RMSE_RECALL_M:g} m, non-consecutive "
                  "fragment pairs, mean over scenes):", "", recalls, ""]
    flagged = {m: v for m, v in by_method.items() if any("flag_catches" in r for r in v.values())}
    if flagged:
        flags = _table(head, [[m, *(_flag_cell(v[c]) if c in v else "" for c in cols)] for m, v in flagged.items()])
        parts += ["`reliable` flag (equivreg's failure check): share of the wrong results it flags / share of the right ones "
                  "it flags too (wrong: > 10° on objects; > 15° or > 0.3 m on scans):", "", flags, ""]
    parts += [f"At {'condition ' + str(last) if ablation else f'max angle {last:g}°'}:", "", detail, "",
              f"recall Chamfer: pairs whose modified Chamfer distance exceeds the ground truth's by at most {CHAMFER_RECALL:.0%} of the "
              "target's squared RMS radius (about a 10° error's; symmetric equivalents count as right). "
              "s/pair: equivreg is batched over the suite's pairs (amortised); the others run pair by pair. "
              "`equivreg benchmark speed` times one pair alone too."]
    if res.get("per_class"):
        classes = sorted({c for v in res["per_class"].values() for c in v})
        methods = list(res["per_class"])
        parts += ["", "Per class, mean rotation error (°) at the largest angle:", "",
                  _table(["class", *methods], [[c, *(_cell(res["per_class"][m][c]) if c in res["per_class"][m] else "" for m in methods)] for c in classes])]
    return "\n".join(parts)


def format_speed(res: dict[str, Any]) -> str:
    """The speed table: one pair alone, and batched throughput, per method (same run, same pairs)."""
    ref = next((r["pairs_per_s_batched"] for r in res["results"] if r["method"] == "fpfh-ransac"), None)
    rows = [[r["method"], f"{r['seconds_single'] * 1e3:.1f}", f"{r['pairs_per_s_batched']:.1f}",
             f"{r['pairs_per_s_batched'] / ref:.2f}×" if ref else "", str(r["n"])] for r in res["results"]]
    note = f"\n\nMedians of {res['results'][0].get('repeats', 1)} runs each; the ratio is batched throughput against fpfh-ransac in the same run."
    return (f"**speed** — {res['dataset']}\n\n"
            + _table(["method", "ms for one pair", "pairs/s (batched)", "vs fpfh-ransac", "pairs"], rows) + note)


def format_quoted(suite: str) -> str:
    """The paper's published numbers for the learned peers, labelled as quoted (not run here)."""
    if suite == "ablation-neighbours":
        rows = [[k, *(_cell(x) for x in v)] for k, v in QUOTED_ABLATION.items()]
        return "Quoted from the paper's supplement (full ModelNet40, trained models; not run here):\n\n" + _table(["sampling", "noise-free", "noise", "density"], rows)
    if suite not in QUOTED:
        return ""
    rows = [[k, *(_cell(x) for x in v)] for k, v in QUOTED[suite].items()]
    return "Quoted from the paper (its full test sets and trained models; not run here):\n\n" + _table(["method", "0", "30", "60", "90", "120", "150", "180"], rows)


def write_json(res: dict[str, Any], path: str | Path) -> None:
    """Write a suite's results as JSON, atomically (a killed run leaves the old file)."""
    atomic_write_text(path, json.dumps(res, indent=2))


#: Line styles cycled with the colours, so that no two of up to 20 methods look alike and lines that
#: coincide (e.g. methods exact on rotated copies) stay visible as different dashes and markers.
_STYLES = (("-", "o"), ("--", "s"), (":", "^"), ("-.", "D"))


def plot_suite(res: dict[str, Any], path: str | Path) -> None:
    """Mean rotation error against the max initial angle, one line per method (log scale); every
    method its own colour (tab20) and dash/marker, the legend beside the axes, the title wrapped."""
    import textwrap

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    by_method: dict[str, list[tuple[float, float]]] = defaultdict(list)
    several = len(_conditions(res)) > 1
    for r in res["results"]:
        by_method[f"{r['method']} ({r['condition']})" if several else r["method"]].append((r["max_angle"], r["mean_deg"]))
    colours = plt.get_cmap("tab20").colors
    fig, ax = plt.subplots(figsize=(8.6, 4.4), dpi=120)
    for k, (m, pts) in enumerate(by_method.items()):
        pts.sort()
        line, marker = _STYLES[(k + k // 20) % len(_STYLES)]  # past 20 lines the colours repeat, the styles shift
        ax.plot([a for a, _ in pts], [max(e, 1e-6) for _, e in pts], linestyle=line, marker=marker, markersize=4,
                color=colours[(2 * k) % 20 if k % 20 < 10 else (2 * k + 1) % 20], label=m, alpha=0.9)
    ax.set_yscale("log")
    ax.set_xlabel("max initial rotation angle (°)")
    ax.set_ylabel("mean rotation error (°)")
    ax.set_title("\n".join(textwrap.wrap(f"{res['suite']} — {res['dataset']}", 80)), fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.01, 1.0), borderaxespad=0.0, ncol=1 + len(by_method) // 24)
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp)
    plt.close(fig)


def plot_example(suite: str, path: str | Path, *, weights: str | None = None, dataset: str = "modelnet40", seed: int = 0,
                 asymmetric: bool = False) -> None:
    """A picture of one pair of ``suite`` (its first pair at 180°, from the run's data options) before
    and after the default registration (:func:`equivreg.plot.plot_registration`)."""
    from ..plot import plot_registration
    from ..registration import register
    from .benchmark import make_cases

    cases, label = make_cases(suite, (180.0,), limit=1, dataset=dataset, seed=seed, asymmetric=asymmetric)
    case = cases[0]
    result = register(case.pair.source, case.pair.target, model=weights)
    plot_registration(case.pair.source, case.pair.target, result, path,
                      title=f"{suite}: {case.category or 'a pair'}, 180° ({label})")


#: What the equivreg rows are (the baselines' parameters are in ``equivreg/evaluate/methods.py``).
METHODS_NOTE = (
    "`equivreg` is `register`'s default (`--align verify --refine fast`): the rotations between the principal frames "
    "(four sign choices of the axes, or, where two variances are within 20 %, 24 turns about the third axis and the "
    "learned-feature rotation: the encoder runs for those pairs only, `--features auto`), each polished by five point-to-plane ICP steps on up to 1024 points of each cloud, "
    "widened by up to 32 FPFH-RANSAC poses when even the best fit is poor (over 0.6 of the "
    "target's point spacings), the best fit kept — there, where the inputs are at most 1024 points, the poses fitting "
    "within twice the best polished ten steps more and the learned judge of fit choosing among them; `equivreg+icp` refines the 4 best distinct polished poses by "
    "point-to-plane ICP (small_gicp) on every point and keeps the best of them; `equivreg(search)` always adds 128 hypotheses spread over all rotations (`--align search`, on the "
    "scan suites and in the speed table); the closed forms, "
    "unrefined: `equivreg(verify)` the same hypotheses compared as they are, `equivreg(features)` the paper's method "
    "alone (Kabsch on the features), `equivreg(axes)` the principal axes signed by the features. The baselines' "
    "parameters are listed in `equivreg/evaluate/methods.py`."
)


def results_page(results: list[dict[str, Any]], *, weights: str, command: str, plots: dict[str, str]) -> str:
    """The whole results page (``docs/results.md``)."""
    head = [
        "# equivreg benchmark results",
        "",
        f"Generated by `{command}` on {date.today()} — {platform.machine()}, {torch.get_num_threads()} CPU threads, "
        f"torch {torch.__version__}; weights `{weights}`. Every method ran on the same pairs; rotation errors are "
        "isotropic (as RPM-Net), the Chamfer column is RPM-Net's modified Chamfer distance (insensitive to symmetric shapes) "
        "and recall Chamfer the pairs it counts as right.",
        "",
        METHODS_NOTE,
        "",
    ]
    body = []
    for res in results:
        body += [f"## {res['suite']}", "", format_speed(res) if res["suite"] == "speed" else format_suite(res), ""]
        if res["suite"] in plots:
            body += [f"![{res['suite']}]({plots[res['suite']]})", ""]
        if f"{res['suite']} example" in plots:
            body += [f"One pair (the default, before and after): ![{res['suite']} example]({plots[res['suite'] + ' example']})", ""]
        quoted = format_quoted(res["suite"])
        if quoted:
            body += [quoted, ""]
    return "\n".join(head + body)
