#!/bin/bash
# A/B of PRUNE_POINTS (session 15): the polish's steps up to the prune on every ⌈N / 256⌉-th source
# point. The partial suites against ../judge-ab2/ (the same pairs and code but for this change: the
# polish's matmuls of session 14 left every answer within 7e-16); the whole-object suites against the
# commit before (BASE: a worktree of it, its src first on PYTHONPATH). OUT defaults to runs/prune.
cd /work/main
OUT=${OUT:-runs/prune}; mkdir -p $OUT
B=".venv/bin/equivreg benchmark"
for s in modelnet-noise modelnet-density modelnet-resample; do
  $B $s --limit 40 --methods "equivreg" --json $OUT/$s.json > $OUT/$s.md 2>&1
  [ -n "$BASE" ] && PYTHONPATH=$BASE/src $B $s --limit 40 --methods "equivreg" --json $OUT/base-$s.json > $OUT/base-$s.md 2>&1
done
for s in 3dmatch modelnet-partial virtual-views scan-to-model; do
  extra=""; [ $s = modelnet-partial ] && extra="--asymmetric"
  $B $s $extra --limit 40 --methods "equivreg,equivreg+icp" --json $OUT/$s.json > $OUT/$s.md 2>&1
done
$B 7scenes-partial --limit 40 --methods "equivreg" --json $OUT/7scenes-partial.json > $OUT/7scenes-partial.md 2>&1
echo done > $OUT/DONE
