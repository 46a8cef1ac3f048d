#!/usr/bin/env bash
# The 1M-step Walker2d-v5 study of DP-SAC against SAC (docs/study/walker2d-1m/plan.md), one restartable command:
#   bash experiments/walker2d_1m.sh     start it, or go on after any interruption (finished runs are skipped,
#                                       unfinished ones resume from their checkpoints on this machine)
# It is `dpsac study run` on the study's plan file: the clone of the planned commit, its environment, the runs and
# the cache under the plan's root (~/walker1m), each finished run's records committed, a log row for each start
# and stop in docs/study/walker2d-1m/log.md.
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/dpsac ] || bash scripts/setup.sh
exec .venv/bin/dpsac study run docs/study/walker2d-1m/plan.toml "$@"
