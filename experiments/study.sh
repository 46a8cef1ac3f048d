#!/usr/bin/env bash
# The pre-registered 100,000-step study of DP-SAC against SAC on four tasks (docs/study/plan.md), one restartable
# command (every run of it is done and committed: on a new machine it puts the records back and trains nothing):
#   bash experiments/study.sh
# It is `dpsac study run` on the study's plan file; the root ~/study holds the clone of the planned commit, its
# environment, the runs and the cache; the final policies stay beside the runs there (experiments/make_trained.py
# --retrain trains a lost one again).
set -euo pipefail
cd "$(dirname "$0")/.."
[ -x .venv/bin/dpsac ] || bash scripts/setup.sh
exec .venv/bin/dpsac study run docs/study/plan.toml "$@"
