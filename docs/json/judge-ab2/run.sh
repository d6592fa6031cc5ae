#!/bin/bash
# A/B of the judge refitted with whole-pose labels and scene pairs (session 14), JUDGE_OVERRIDE 0,
# against session 13's ../judge-ab/ (the same pairs). OUT defaults to runs/ab4. The first run, at
# JUDGE_MARGIN 1.5, gave the *.json here; the same without 7scenes-partial at the shipped 2.5 the
# m25-*.json (estimates identical; only the flag's catches and false flags differ).
cd /work/main
OUT=${OUT:-runs/ab4}; mkdir -p $OUT
B=".venv/bin/equivreg benchmark"
for s in 3dmatch modelnet-partial virtual-views scan-to-model; do
  extra=""; [ $s = modelnet-partial ] && extra="--asymmetric"
  $B $s $extra --limit 40 --methods "equivreg,equivreg+icp" --json $OUT/$s.json > $OUT/$s.md 2>&1
done
$B 7scenes-partial --limit 40 --methods "equivreg" --json $OUT/7scenes-partial.json > $OUT/7scenes-partial.md 2>&1
echo done > $OUT/DONE
