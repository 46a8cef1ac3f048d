#!/usr/bin/env bash
# The pre-registered 100,000-step study of DP-SAC against SAC on four tasks (docs/study/plan.md), one restartable
# command:
#   bash experiments/study.sh       start it, or go on after any interruption (finished runs are skipped,
#                                   unfinished ones resume from their checkpoints on this machine)
# STUDY_ROOT (default ~/study) holds the clone of the planned commit, its environment, the runs and the cache; the
# final policies stay beside the runs there (experiments/make_trained.py --retrain trains a lost one again).
set -euo pipefail
export STUDY_COMMIT=13148bfd130247361ba6f5559ec868a912b707bc  # the code version the plan fixes
export STUDY_ROOT=${STUDY_ROOT:-$HOME/study}
export STUDY_RECORDS=docs/study/runs STUDY_RUNS=80 STUDY_NAME="the 100k study"
exec bash "$(dirname "$0")/study_runs.sh" --algos sac dpsac --envs Ant-v5 HalfCheetah-v5 Hopper-v5 Walker2d-v5 \
  --seeds 0 1 2 3 4 5 6 7 8 9 --workers 2 --cpus-per-run 1 \
  --set total_steps=100000 --set bias_episodes=5 --set checkpoint_every=10000
