#!/usr/bin/env bash
# The overestimation study, one command: SAC against DP-SAC with both selection rules (min-logp, as the paper's
# formulas print it; max-logp, as its words say), the bias diagnostic on (docs/bias.md), one run per core, task
# after task; then the report (bias.md, bias.png and the returns) into $OUT/report.
#   bash experiments/overestimation.sh [OUT]    runs under OUT (default: ~/dpsac-overestimation)
# Rerun the same command to go on after an interruption: finished runs are skipped, the others resume from their
# checkpoints. Settings, by environment variable:
#   TASKS (Walker2d-v5 Hopper-v5), SEEDS (10 11 12 13 14), STEPS (100000), BIAS_EPISODES (5), WORKERS (one per core),
#   BUDGETS (50000 100000), DPSAC (the dpsac command, default: .venv's), RECORDS (a folder, for example
#   docs/overestimation/runs: the records of every finished run are copied there, by experiments/keep_runs.py,
#   and the report reads its runs from there, so that seeds run in earlier sessions stay in it).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-$HOME/dpsac-overestimation}
TASKS=${TASKS:-Walker2d-v5 Hopper-v5}
# seeds the parity runs (docs/parity, seeds 0-9) have not used: the study's SAC runs, at dpsac's default, are
# then new samples of the parity comparison too, not repeats of runs already there
SEEDS=${SEEDS:-10 11 12 13 14}
STEPS=${STEPS:-100000}
BIAS_EPISODES=${BIAS_EPISODES:-5}
BUDGETS=${BUDGETS:-50000 100000}
DPSAC=${DPSAC:-.venv/bin/dpsac}
# JAX's compilation cache stays out of the working directory
export DPSAC_CACHE_DIR="${DPSAC_CACHE_DIR:-$OUT/.cache}"
workers=()
[ -n "${WORKERS:-}" ] && workers=(--workers "$WORKERS")
common=(--seeds $SEEDS --out "$OUT" "${workers[@]}" --set total_steps="$STEPS" --set bias_episodes="$BIAS_EPISODES"
  --set checkpoint_every=10000)
for task in $TASKS; do
  rc=0
  "$DPSAC" sweep --algos sac --envs "$task" "${common[@]}" || rc=$?
  [ "$rc" != 130 ] || exit 130  # interrupted: the same command goes on
  "$DPSAC" sweep --algos dpsac --envs "$task" "${common[@]}" \
    --variants dpsac-min=select=min-logp dpsac-max=select=max-logp || rc=$?
  [ "$rc" != 130 ] || exit 130
  [ "$rc" = 0 ] || echo "overestimation: some runs of $task failed; see: $DPSAC sweep --status $OUT" >&2
done
src="$OUT"
if [ -n "${RECORDS:-}" ]; then
  "${PYTHON:-.venv/bin/python}" experiments/keep_runs.py "$OUT" "$RECORDS"
  src="$RECORDS"
fi
# shellcheck disable=SC2086  # BUDGETS is a list
"$DPSAC" report "$src" --out "$OUT/report" --budgets $BUDGETS --compare dpsac-min:sac dpsac-max:sac --bootstrap-band
