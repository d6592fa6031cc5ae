#!/bin/bash
# The judged suites again at JUDGE_OVERRIDE 2, JUDGE_MARGIN 1.5, no judge where proposals have support.
cd /work/main
B=".venv/bin/equivreg benchmark"
for s in modelnet-partial virtual-views scan-to-model 3dmatch; do
  extra=""; [ $s = modelnet-partial ] && extra="--asymmetric"
  $B $s $extra --limit 40 --methods "equivreg,equivreg+icp" --json runs/ab/v3-$s.json > runs/ab/v3-$s.md 2>&1
done
$B 3dmatch-whole --angles 180 --limit 40 --methods "equivreg,equivreg(fit),fpfh-ransac+icp" --json runs/ab/v3-3dmatch-whole.json > runs/ab/v3-3dmatch-whole.md 2>&1
echo done > runs/ab/DONE3
