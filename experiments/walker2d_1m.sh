#!/usr/bin/env bash
# The 1M-step Walker2d-v5 study of DP-SAC against SAC (docs/study/walker2d-1m/plan.md), one restartable command:
#   bash experiments/walker2d_1m.sh     start it, or go on after any interruption (finished runs are skipped,
#                                       unfinished ones resume from their checkpoints on this machine)
# STUDY_ROOT (default ~/walker1m) holds the clone of the planned commit, its environment, the runs and the cache.
set -euo pipefail
export STUDY_COMMIT=1b214c2bba3cb80b033b434d5df15145d5d76704  # the code version the plan fixes
export STUDY_ROOT=${STUDY_ROOT:-$HOME/walker1m}
export STUDY_RECORDS=docs/study/walker2d-1m/runs STUDY_RUNS=10 STUDY_NAME="Walker2d-v5 at 1M"
exec bash "$(dirname "$0")/study_runs.sh" --algos sac dpsac --envs Walker2d-v5 --seeds 0 1 2 3 4 \
  --workers 2 --cpus-per-run 1 --set total_steps=1000000 --set bias_episodes=5 --set checkpoint_every=10000
