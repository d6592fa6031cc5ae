#!/bin/bash
# A/B of Open3D's tensor API for normals and FPFH (session 15) against ../prune-points/ (the commit
# before: the same pairs and code but for this change). The normals agree to ~3e-6°, FPFH of equal
# normals to the bit; RANSAC's matches of nearly equal descriptors can still differ, so the partial
# suites' answers move within their noise.
cd "$(dirname "$0")/../../.."
benchmarks/ab_suites.sh runs/o3dt
