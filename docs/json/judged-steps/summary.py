"""JUDGED_STEPS against ../o3d-tensor/: per suite and method, over every max angle, mean / recall@5° (RR) / flag catches /
false flags / seconds a pair.  .venv/bin/python docs/json/judged-steps/summary.py docs/json/judged-steps"""
import sys, importlib.util
from pathlib import Path
spec = importlib.util.spec_from_file_location("p", "docs/json/prune-points/summary.py"); p = importlib.util.module_from_spec(spec); spec.loader.exec_module(p)
new_dir = Path(sys.argv[1])
import json, numpy as np
for suite in ("modelnet-partial", "virtual-views", "scan-to-model", "3dmatch"):
    f = new_dir / f"{suite}.json"
    if not f.exists(): continue
    old, new = p.summary(Path(f"docs/json/o3d-tensor/{suite}.json")), p.summary(f)
    sec = lambda path: {m: np.mean([r["seconds_per_pair"] for r in json.load(open(path))["results"] if r["method"] == m]) for m in new}
    so, sn = sec(f"docs/json/o3d-tensor/{suite}.json"), sec(f)
    for m in new:
        cells = [f"{s['mean_deg']:.2f} / {s['recall_5deg']:.3f}" + (f" RR {s['registration_recall']:.3f}" if "registration_recall" in s else "") + f" / {s.get('flag_catches', float('nan')):.2f} / {s.get('flag_false', float('nan')):.2f} / {t:.2f}s" for s, t in ((old[m], so[m]), (new[m], sn[m]))]
        print(f"| {suite} | {m} | {cells[0]} | {cells[1]} |")
