#!/bin/bash
# Session 15: FPFH's and the local VN descriptors' poses proposed together (not shipped). The
# proposer change is union.patch (beside this file) on a worktree of 816f9a2:
#     git worktree add /tmp/union 816f9a2 && git -C /tmp/union apply $PWD/docs/json/union/union.patch
# EQ_UNION=1 with descriptors="learned": FPFH's poses, then the weights' learned ones; EQ_UNION=fpfh2:
# FPFH's poses of two RANSAC seeds (the control for "more poses"); EQ_UNION=fpfhr: FPFH's poses at its
# radius and at 1.5 times it. The default alone: ../prune-points/.
cd "$(dirname "$0")/../../.."
B="env PYTHONPATH=/tmp/union/src .venv/bin/equivreg benchmark"
OUT=${OUT:-runs/union}; mkdir -p $OUT
for s in modelnet-partial virtual-views scan-to-model; do
  extra=""; [ $s = modelnet-partial ] && extra="--asymmetric"
  EQ_UNION=1 $B $s $extra --limit 40 --methods "equivreg(learned)@training/tiny-local/last.pt" --json $OUT/$s.json > $OUT/$s.md 2>&1
  EQ_UNION=1 $B $s $extra --limit 40 --methods "equivreg(learned)@init:tiny" --json $OUT/init-$s.json > $OUT/init-$s.md 2>&1
  EQ_UNION=fpfh2 $B $s $extra --limit 40 --methods "equivreg" --json $OUT/fpfh2-$s.json > $OUT/fpfh2-$s.md 2>&1
  EQ_UNION=fpfhr $B $s $extra --limit 40 --methods "equivreg" --json $OUT/fpfhr-$s.json > $OUT/fpfhr-$s.md 2>&1
done
