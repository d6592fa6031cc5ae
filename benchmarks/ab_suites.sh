#!/bin/bash
# The suites an A/B of register's default is judged on, every max angle, 40 shapes / meshes / pairs a
# suite (280 pairs; 378 for 7scenes-partial): the whole-object suites (equivreg), the partial ones and
# 3DMatch's 1024-point samples (equivreg, equivreg+icp), 7scenes-partial (equivreg). Benchmark JSON
# and tables into OUT. With SRC set, the code of that source tree runs instead of the checkout's
# (e.g. a `git worktree` of the commit before: SRC=/tmp/base/src), into OUT/base-*.
#
#     benchmarks/ab_suites.sh OUT [SUITE...]     (default: every suite above)
set -e
OUT=$1; shift; mkdir -p "$OUT"
SUITES=${*:-"modelnet-noise modelnet-density modelnet-resample 3dmatch modelnet-partial virtual-views scan-to-model 7scenes-partial"}
cd "$(dirname "$0")/.."
prefix=""; [ -n "$SRC" ] && prefix="base-"
for s in $SUITES; do
  extra=""; methods="equivreg,equivreg+icp"
  case $s in
    modelnet-partial) extra="--asymmetric" ;;
    modelnet-noise|modelnet-density|modelnet-resample|7scenes-partial) methods="equivreg" ;;
  esac
  PYTHONPATH=${SRC:-} .venv/bin/equivreg benchmark "$s" $extra --limit 40 --methods "$methods" \
    --json "$OUT/$prefix$s.json" > "$OUT/$prefix$s.md" 2>&1
done
echo done > "$OUT/${prefix}DONE"
