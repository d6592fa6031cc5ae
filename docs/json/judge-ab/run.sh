#!/bin/bash
# A/B of the learned judge against the fit (session 13); one suite after another.
cd /work/main
B=".venv/bin/equivreg benchmark"
M4="equivreg,equivreg(fit),equivreg+icp,equivreg+icp(fit)"
$B modelnet-partial --asymmetric --limit 40 --methods "$M4" --json runs/ab/modelnet-partial.json > runs/ab/modelnet-partial.md 2>&1
$B virtual-views --limit 40 --methods "$M4" --json runs/ab/virtual-views.json > runs/ab/virtual-views.md 2>&1
$B scan-to-model --limit 40 --methods "$M4" --json runs/ab/scan-to-model.json > runs/ab/scan-to-model.md 2>&1
$B 3dmatch --limit 40 --methods "$M4" --json runs/ab/3dmatch.json > runs/ab/3dmatch.md 2>&1
$B 7scenes-partial --limit 40 --methods "equivreg,equivreg(fit)" --json runs/ab/7scenes-partial.json > runs/ab/7scenes-partial.md 2>&1
for s in modelnet-noise modelnet-density modelnet-resample; do
  $B $s --limit 40 --methods "equivreg,equivreg(fit)" --json runs/ab/$s.json > runs/ab/$s.md 2>&1
done
$B 3dmatch-whole --angles 180 --limit 40 --methods "equivreg,equivreg(fit),fpfh-ransac+icp" --json runs/ab/3dmatch-whole.json > runs/ab/3dmatch-whole.md 2>&1
echo done > runs/ab/DONE
