"""Calibration of the failure flag (``RegistrationResult.reliable``) on pairs outside the results page's.

    .venv/bin/python benchmarks/calibrate_reliable.py [--suites 3dmatch,virtual-views] [--refine fast,icp]
                                                      [--seed 7] [--limit N] [--out calibration.json] [--smoke]

Per suite: every pair ``make_cases`` builds at 180° with ``--seed`` (the page uses seed 0), minus the
pairs a ``--limit`` of 20, 30, 40, 60 or 100 would pick (this script's own ``--limit N``: N of
those, evenly spread); registered with ``register``'s defaults (and
each ``--refine``). Prints, per suite and mode, the flag's catch rate (wrong results flagged) and
false-flag rate (right ones flagged) for the current constants and for other ``RELIABLE_RMSE``
values, and the spread of the fit statistics of right and wrong results. Wrong: the benchmark's
definition (> 10° on objects; > 15° or > 0.3 m on scans).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from equivreg.data.sampling import evenly_spaced
from equivreg.evaluate.benchmark import _evaluate, _wrong, make_cases
from equivreg.evaluate.metrics import flag_rates
from equivreg.registration import defaults, register_many

PAGE_LIMITS = (20, 30, 40, 60, 100)
RMSE_CANDIDATES = (0.38, 0.40, 0.41, 0.42, 0.44, 0.46, 0.48, 0.50, 0.51, 0.52, 0.53, 0.55, 0.60)


def calibration_cases(suite: str, seed: int, smoke: bool, limit: int | None = None):
    cases, label = make_cases(suite, (180.0,), limit=None, seed=seed)
    page = set().union(*(evenly_spaced(len(cases), k) for k in PAGE_LIMITS))
    kept = [c for i, c in enumerate(cases) if i not in page]
    if limit is not None:
        kept = [kept[k] for k in evenly_spaced(len(kept), limit)]
    return (kept[:4] if smoke else kept), label


def statistics(cases, refine: str) -> list[dict]:
    results = register_many([(c.pair.source, c.pair.target) for c in cases], refine=refine, seed=0)
    scores = _evaluate(cases, [r.transformation for r in results], np.random.default_rng(0))
    return [{"wrong": bool(_wrong(c, s)), "rot": s["rot"], "ambiguous": bool(r.ambiguous), "fitness": r.fitness,
             "rmse_ratio": r.inlier_rmse / r.inlier_threshold, "reliable": bool(r.reliable), "surface": r.diagnostics.surface_fit}
            for c, r, s in zip(cases, results, scores)]


def rates_at(rows: list[dict], rmse: float) -> dict[str, float | None]:
    """:func:`~equivreg.evaluate.metrics.flag_rates` with the RMSE limit (``RELIABLE_RMSE`` or, for
    surface fits, ``RELIABLE_RMSE_SURFACE``) at ``rmse``, the other checks as shipped."""
    flagged = [r["ambiguous"] or r["fitness"] < defaults.RELIABLE_FITNESS or r["rmse_ratio"] > rmse for r in rows]
    return flag_rates(flagged, [r["wrong"] for r in rows])


def report(name: str, rows: list[dict]) -> None:
    """Per flag regime (``Diagnostics.surface_fit`` picks the constant), the rates at every candidate."""
    for surface in sorted({bool(r.get("surface")) for r in rows}):
        report_regime(f"{name}{', surface fit' if surface else ''}", [r for r in rows if bool(r.get("surface")) == surface], surface)


def report_regime(name: str, rows: list[dict], surface: bool) -> None:
    wrong = np.array([r["wrong"] for r in rows])
    print(f"\n{name}: {len(rows)} pairs, {wrong.sum()} wrong")
    now = defaults.RELIABLE_RMSE_SURFACE if surface else defaults.RELIABLE_RMSE
    print(f"  {'RELIABLE_RMSE_SURFACE' if surface else 'RELIABLE_RMSE'}  catch  false flag")
    for t in sorted({*RMSE_CANDIDATES, now}):
        rates = rates_at(rows, t)
        c, f = (float("nan") if rates[k] is None else rates[k] for k in ("flag_catches", "flag_false"))
        print(f"  {t:.2f}{' (now)' if t == now else '      '}    {c:.2f}   {f:.2f}")
    for key in ("fitness", "rmse_ratio"):
        v = np.array([r[key] for r in rows])
        for what, m in (("right", ~wrong), ("wrong", wrong)):
            if m.any():
                print(f"  {key:10s} {what}: 10/25/50/75/90 % = {np.percentile(v[m], [10, 25, 50, 75, 90]).round(3).tolist()}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--suites", default="3dmatch,virtual-views")
    ap.add_argument("--refine", default="fast,icp")
    ap.add_argument("--seed", type=int, default=7)
    ap.add_argument("--limit", type=int, help="N of the calibration pairs per suite, evenly spread (default all)")
    ap.add_argument("--out", help="write every pair's statistics here (JSON)")
    ap.add_argument("--smoke", action="store_true", help="4 pairs per suite (checks that the script runs)")
    a = ap.parse_args()
    everything = {}
    for suite in a.suites.split(","):
        cases, label = calibration_cases(suite, a.seed, a.smoke, a.limit)
        print(f"{suite}: {label}; {len(cases)} calibration pairs", flush=True)
        for refine in a.refine.split(","):
            rows = statistics(cases, refine)
            everything[f"{suite}/{refine}"] = rows
            report(f"{suite}, refine={refine}", rows)
    if a.out:
        with open(a.out, "w") as f:
            json.dump(everything, f)


if __name__ == "__main__":
    main()
