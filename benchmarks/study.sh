#!/usr/bin/env bash
# The pre-registered study of DP-SAC against SAC (docs/study/plan.md), one restartable command:
#   bash benchmarks/study.sh          start it, or go on after any interruption (finished runs are skipped,
#                                     unfinished ones resume from their checkpoints)
# It trains from a clone of the planned commit with its own virtual environment, both outside the work tree
# (STUDY_ROOT, default ~/study: code/, runs/, cache/), one run per core, and copies every finished run's records
# into docs/study/runs/, committing each there (only those paths), so that a new machine loses at most the
# runs in progress; on a new machine those records are put back under STUDY_ROOT/runs/, so the sweep skips them.
# The final policies stay beside the runs under STUDY_ROOT/runs/, on the machine that trained them
# (experiments/agents.py --retrain trains a lost one again, checked against its records).
set -euo pipefail
REPO="$(cd "$(dirname "$0")/.." && pwd)"
ROOT=${STUDY_ROOT:-$HOME/study}
COMMIT=13148bfd130247361ba6f5559ec868a912b707bc  # the code version the plan fixes
RECORDS="$REPO/docs/study/runs"
die() { echo "study: $*" >&2; exit 1; }
mkdir -p "$ROOT"
if [ ! -d "$ROOT/code/.git" ]; then
  git clone -q "$REPO" "$ROOT/code"
  git -C "$ROOT/code" checkout -q "$COMMIT"
fi
[ "$(git -C "$ROOT/code" rev-parse HEAD)" = "$COMMIT" ] || die "$ROOT/code is not at the planned commit $COMMIT"
[ -x "$ROOT/code/.venv/bin/dpsac" ] || bash "$ROOT/code/scripts/setup.sh"
export DPSAC_CACHE_DIR="$ROOT/cache" JAX_PLATFORMS=cpu
# on a new machine the committed records of the finished runs are all that is left of them: put them back where
# the sweep looks, so that it skips those runs (their status says done) instead of training them again
for record in "$RECORDS"/*/*/seed_*; do
  [ -f "$record/status.json" ] || continue
  run="$ROOT/runs/${record#"$RECORDS"/}"
  [ -e "$run/status.json" ] && continue
  mkdir -p "$run" && cp -p "$record"/* "$run"/
  echo "study: $run put back from its committed records"
done
keep() {
  "$ROOT/code/.venv/bin/python" "$ROOT/code/benchmarks/keep_runs.py" "$ROOT/runs" "$RECORDS" >/dev/null
  if [ -n "$(git -C "$REPO" status --porcelain -- docs/study/runs)" ]; then
    git -C "$REPO" add -- docs/study/runs
    git -C "$REPO" commit -q -m "records: the study's finished runs so far ($(find "$RECORDS" -name status.json | wc -l) of 80)" \
      -- docs/study/runs || echo "study: could not commit the records now; the next pass will" >&2
  fi
}
# the records are kept every few minutes while the sweep trains, and once more at its end
( while sleep 300; do keep || true; done ) &
keeper=$!
trap 'kill "$keeper" 2>/dev/null || true' EXIT
rc=0
"$ROOT/code/.venv/bin/dpsac" sweep --algos sac dpsac --envs Ant-v5 HalfCheetah-v5 Hopper-v5 Walker2d-v5 \
  --seeds 0 1 2 3 4 5 6 7 8 9 --out "$ROOT/runs" --workers 2 --cpus-per-run 1 \
  --set total_steps=100000 --set bias_episodes=5 --set checkpoint_every=10000 || rc=$?
keep
exit "$rc"
