#!/bin/bash
# JUDGED_STEPS = 10 (session 16) on the suites where the judge is asked, against ../o3d-tensor/ (the same
# pairs; the code before it gives those answers to the bit). Measured with the extra steps on both
# methods; the shipped code skips them where ICP follows (refine="icp"), whose answers are then
# ../o3d-tensor/'s. Summary: .venv/bin/python docs/json/judged-steps/summary.py docs/json/judged-steps
cd "$(dirname "$0")/../../.."
benchmarks/ab_suites.sh runs/js10 modelnet-partial virtual-views scan-to-model 3dmatch
