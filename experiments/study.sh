#!/usr/bin/env bash
# The pre-registered study of DP-SAC against SAC (docs/study/plan.md), one restartable command:
#   bash experiments/study.sh         start it, or go on after any interruption (finished runs are skipped,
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
DIVERGED="$REPO/docs/study/diverged"  # the records of runs the trainer stopped as diverged, kept apart
die() { echo "study: $*" >&2; exit 1; }
mkdir -p "$ROOT"
if [ ! -d "$ROOT/code/.git" ]; then
  git clone -q "$REPO" "$ROOT/code"
  git -C "$ROOT/code" checkout -q "$COMMIT"
fi
[ "$(git -C "$ROOT/code" rev-parse HEAD)" = "$COMMIT" ] || die "$ROOT/code is not at the planned commit $COMMIT"
[ -x "$ROOT/code/.venv/bin/dpsac" ] || bash "$ROOT/code/scripts/setup.sh"
export DPSAC_CACHE_DIR="$ROOT/cache" JAX_PLATFORMS=cpu
# on a new machine the committed records of the finished (and diverged) runs are all that is left of them: put them
# back where the sweep looks, so that it skips those runs instead of training them again
for kept in "$RECORDS" "$DIVERGED"; do
  for record in "$kept"/*/*/seed_*; do
    [ -f "$record/status.json" ] || continue
    run="$ROOT/runs/${record#"$kept"/}"
    [ -e "$run/status.json" ] && continue
    mkdir -p "$run" && cp -p "$record"/* "$run"/
    echo "study: $run put back from its committed records"
  done
done
# a run the trainer stopped as diverged is a result, not a crash (the plan), and is never trained again
diverged_runs() {
  "$ROOT/code/.venv/bin/python" - "$ROOT/runs" <<'PY'
import json, sys
from pathlib import Path
for status in sorted(Path(sys.argv[1]).glob("*/*/seed_*/status.json")):
    try:
        if json.loads(status.read_text()).get("state") == "diverged":
            print(status.parent.relative_to(sys.argv[1]).as_posix())
    except (OSError, ValueError):  # a status being written: read again on the next pass
        pass
PY
}
keep() {
  "$ROOT/code/.venv/bin/python" "$ROOT/code/benchmarks/keep_runs.py" "$ROOT/runs" "$RECORDS" >/dev/null
  local name
  for name in $(diverged_runs); do  # keep_runs keeps finished runs only: these go apart, for the page's rule
    mkdir -p "$DIVERGED/$name"
    for f in config.json status.json eval.csv progress.csv; do
      [ -f "$ROOT/runs/$name/$f" ] && cp -p "$ROOT/runs/$name/$f" "$DIVERGED/$name/"
    done
  done
  if [ -n "$(git -C "$REPO" status --porcelain -- docs/study/runs docs/study/diverged)" ]; then
    git -C "$REPO" add -- docs/study/runs $([ -d "$DIVERGED" ] && echo docs/study/diverged)
    git -C "$REPO" commit -q -m "records: the study's finished runs so far ($(find "$RECORDS" -name status.json | wc -l) of 80)" \
      -- docs/study/runs $([ -d "$DIVERGED" ] && echo docs/study/diverged) \
      || echo "study: could not commit the records now; the next pass will" >&2
  fi
}
# the sweep would resume a diverged run as it resumes a failed one: each is held locked here while the sweep runs,
# so that the sweep finds it "being trained by another process" and leaves it alone
keep
mkdir -p "$ROOT/runs/_sweep/locks"
for name in $(diverged_runs); do
  exec {fd}>"$ROOT/runs/_sweep/locks/${name//\//__}.lock"
  flock -n "$fd" || die "$name is locked by another process: is another study.sh running?"
  echo "study: $name diverged; its records are in docs/study/diverged/ and it is not trained again"
done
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
