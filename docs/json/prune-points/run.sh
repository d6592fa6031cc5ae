#!/bin/bash
# A/B of PRUNE_POINTS (session 15): the polish's steps up to the prune on every ⌈N / 256⌉-th source
# point. The partial suites against ../judge-ab2/ (the same pairs and code but for this change: the
# polish's matmuls of session 14 left every answer within 7e-16); the whole-object suites also against
# the commit before (a worktree of 763a586 at /tmp/base).
cd "$(dirname "$0")/../../.."
benchmarks/ab_suites.sh runs/prune
SRC=/tmp/base/src benchmarks/ab_suites.sh runs/prune modelnet-noise modelnet-density modelnet-resample
