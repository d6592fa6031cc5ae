#!/bin/bash
# JUDGED_RATIO = 2 and the judged steps as one polish (session 17), the default on the suites where the judge
# is asked (--refine icp takes neither), every max angle, 40 shapes / meshes / pairs a suite, into OUT
# (default: this folder). The side runs every-pose-*.json (JUDGED_RATIO = inf: the one-polish change alone)
# and ratio-1.5-*.json were made with that value in defaults.py. Summary: summary.py OUT
OUT=${1:-$(dirname "$0")}; mkdir -p "$OUT"
cd "$(dirname "$0")/../../.."
for s in modelnet-partial virtual-views scan-to-model 3dmatch; do
  extra=""; [ $s = modelnet-partial ] && extra="--asymmetric"
  .venv/bin/equivreg benchmark $s $extra --limit 40 --methods equivreg --json "$OUT/$s.json" > "$OUT/$s.md" 2>&1
done
