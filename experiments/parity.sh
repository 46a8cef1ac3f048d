#!/usr/bin/env bash
# The parity check, one command: dpsac's SAC and TD3 beside Stable-Baselines3's at the same settings (Table 1),
# each evaluated by dpsac's protocol, one run per core, task after task; then the report, with compare.md: each
# dpsac agent against SB3's on each task at each budget (the difference of the means with its bootstrap interval);
# $OUT/report-window/compare.md the same with each seed scored by the mean of its last five evaluations.
#   bash experiments/parity.sh [OUT]       runs under OUT (default: ~/dpsac-parity), results in $OUT/report
# Rerun the same command to go on after an interruption: finished runs are skipped, the others (dpsac's and SB3's)
# resume from their checkpoints. Settings, by environment variable:
#   TASKS (Hopper-v5 Walker2d-v5), ALGOS (sac td3), SEEDS (0 1 2 3 4), STEPS (100000), WORKERS (one per core),
#   BUDGETS (50000 100000: the steps the parity table reads), DPSAC (the dpsac command, default: .venv's),
#   RECORDS (a folder, for example docs/parity/runs: the records of every finished run are copied there, by
#   experiments/keep_runs.py, and the report reads its runs from there, so seeds run in earlier sessions, whose
#   run directories are gone, stay in it).
# Needs the [bench] extra: pip install -e '.[dev,bench]' (torch's CPU build: pip install torch==2.13.0 first).
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${1:-$HOME/dpsac-parity}
TASKS=${TASKS:-Hopper-v5 Walker2d-v5}
ALGOS=${ALGOS:-sac td3}
SEEDS=${SEEDS:-0 1 2 3 4}
STEPS=${STEPS:-100000}
BUDGETS=${BUDGETS:-50000 100000}
DPSAC=${DPSAC:-.venv/bin/dpsac}
# JAX's compilation cache stays out of the working directory
export DPSAC_CACHE_DIR="${DPSAC_CACHE_DIR:-$OUT/.cache}"
workers=()
[ -n "${WORKERS:-}" ] && workers=(--workers "$WORKERS")
for task in $TASKS; do
  rc=0
  # shellcheck disable=SC2086  # ALGOS and SEEDS are lists
  "$DPSAC" sweep --algos $ALGOS --impls dpsac sb3 --envs "$task" --seeds $SEEDS --out "$OUT" "${workers[@]}" \
    --set total_steps="$STEPS" --set checkpoint_every=10000 || rc=$?
  [ "$rc" != 130 ] || exit 130  # interrupted: the same command goes on
  [ "$rc" = 0 ] || echo "parity: some runs of $task failed; see: $DPSAC sweep --status $OUT" >&2
done
src="$OUT"
if [ -n "${RECORDS:-}" ]; then
  "${PYTHON:-.venv/bin/python}" experiments/keep_runs.py "$OUT" "$RECORDS"
  src="$RECORDS"
fi
src=$(realpath "$src")
# the report reads the complete pairs only (a seed of an algorithm whose dpsac and SB3 runs are both done) of
# this call's TASKS, ALGOS and SEEDS, linked into one root, so that an unfinished seed does not cut every curve
# short (the defaults give the protocol's 5 seeds; SEEDS="0 1 ... 9" ALGOS=sac adds SAC's further seeds)
root="$OUT/report-root"
rm -rf "$root"
mkdir -p "$root"
ln -s "$src/_sweep" "$root/_sweep"
done_run() { grep -qs '"state": "done"' "$1/status.json"; }
compares=()
for task in $TASKS; do
  for algo in $ALGOS; do
    for seed in $SEEDS; do
      ours="$src/$task/$algo/seed_$seed" theirs="$src/$task/sb3-$algo/seed_$seed"
      done_run "$ours" && done_run "$theirs" \
        || { echo "parity: $task $algo seed $seed is not complete yet; left out of the report" >&2; continue; }
      mkdir -p "$root/$task/$algo" "$root/$task/sb3-$algo"
      ln -s "$ours" "$root/$task/$algo/seed_$seed"
      ln -s "$theirs" "$root/$task/sb3-$algo/seed_$seed"
      [[ " ${compares[*]} " == *" $algo:sb3-$algo "* ]] || compares+=("$algo:sb3-$algo")
    done
  done
done
# shellcheck disable=SC2086
"$DPSAC" report "$root" --out "$OUT/report" --budgets $BUDGETS --compare "${compares[@]}" --bootstrap-band
# the same comparison with each seed scored by its last five evaluations before the budget, not its one at it
# shellcheck disable=SC2086
"$DPSAC" report "$root" --out "$OUT/report-window" --budgets $BUDGETS --compare "${compares[@]}" \
  --compare-window 25000
