#!/usr/bin/env bash
# A pre-registered study's runs, restartable: the clone of its planned commit, the clone's own environment, the
# sweep, and the finished runs' records committed as they finish. A study's own script sets the variables and
# execs this one (experiments/walker2d_1m.sh; experiments/study.sh):
#   STUDY_COMMIT   the code version the plan fixes          STUDY_ROOT     code/, runs/, cache/ (outside the work tree)
#   STUDY_RECORDS  where finished runs' records go (repo)   STUDY_RUNS     how many runs the plan has (for the messages)
#   STUDY_NAME     a few words for the commit messages      then the sweep's options as arguments (without --out)
# The script runs from a copy of itself under STUDY_ROOT, so that edits to the work tree never reach a running
# study. Finished (and diverged) runs' records are committed under STUDY_RECORDS (and its sibling diverged/);
# on a new machine they are put back under STUDY_ROOT/runs/, so that the sweep skips them. A study root records
# the CPU kind it trains on: on another kind its unfinished runs are set aside and start again from step 0.
set -euo pipefail
: "${STUDY_COMMIT:?} ${STUDY_ROOT:?} ${STUDY_RECORDS:?} ${STUDY_RUNS:?} ${STUDY_NAME:?}"
REPO=${STUDY_REPO:-$(cd "$(dirname "$0")/.." && pwd)}
die() { echo "study: $*" >&2; exit 1; }
mkdir -p "$STUDY_ROOT"
if [ -z "${STUDY_COPY:-}" ]; then
  cp "$0" "$STUDY_ROOT/.study_runs.sh"
  STUDY_REPO=$REPO STUDY_COPY=1 exec bash "$STUDY_ROOT/.study_runs.sh" "$@"
fi
RECORDS="$REPO/$STUDY_RECORDS"
DIVERGED="$(dirname "$RECORDS")/diverged"  # runs the trainer stopped as diverged, kept apart
if [ ! -d "$STUDY_ROOT/code/.git" ]; then
  git clone -q "$REPO" "$STUDY_ROOT/code"
  git -C "$STUDY_ROOT/code" checkout -q "$STUDY_COMMIT"
fi
[ "$(git -C "$STUDY_ROOT/code" rev-parse HEAD)" = "$STUDY_COMMIT" ] || die "$STUDY_ROOT/code is not at the planned commit $STUDY_COMMIT"
[ -x "$STUDY_ROOT/code/.venv/bin/dpsac" ] || bash "$STUDY_ROOT/code/scripts/setup.sh"
PY="$STUDY_ROOT/code/.venv/bin/python"
export DPSAC_CACHE_DIR="$STUDY_ROOT/cache" JAX_PLATFORMS=cpu
# the CPU kind: the instruction sets a run's digits follow (dpsac.runs.provenance.cpu_isa, as config.json has them)
isa="$("$PY" -c 'from dpsac.runs import hardware; print(" ".join(hardware()["cpu_isa"]))')"  # as older commits have it too
if [ -f "$STUDY_ROOT/cpu_isa" ] && [ "$(cat "$STUDY_ROOT/cpu_isa")" != "$isa" ]; then
  aside="$STUDY_ROOT/set-aside/$(date -u +%Y%m%dT%H%M%SZ)"
  for status in "$STUDY_ROOT"/runs/*/*/seed_*/status.json; do
    [ -f "$status" ] || continue
    run="$(dirname "$status")"
    grep -q '"state": *"\(done\|diverged\)"' "$status" && continue
    dest="$aside/${run#"$STUDY_ROOT/runs/"}"
    mkdir -p "$(dirname "$dest")" && mv "$run" "$dest"
    echo "study: ${run#"$STUDY_ROOT/runs/"} trained on another CPU kind ($(cat "$STUDY_ROOT/cpu_isa")); set aside in $aside, it starts again from step 0"
  done
fi
echo "$isa" > "$STUDY_ROOT/cpu_isa"
# on a new machine the committed records of the finished (and diverged) runs are all that is left of them
for kept in "$RECORDS" "$DIVERGED"; do
  for record in "$kept"/*/*/seed_*; do
    [ -f "$record/status.json" ] || continue
    run="$STUDY_ROOT/runs/${record#"$kept"/}"
    [ -e "$run/status.json" ] && continue
    mkdir -p "$run" && cp -p "$record"/* "$run"/
    echo "study: $run put back from its committed records"
  done
done
diverged_runs() {
  "$PY" - "$STUDY_ROOT/runs" <<'PY'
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
keep_runs="$STUDY_ROOT/code/experiments/keep_runs.py"
[ -f "$keep_runs" ] || keep_runs="$STUDY_ROOT/code/benchmarks/keep_runs.py"  # where older commits have it
keep() {
  compgen -G "$STUDY_ROOT/runs/*/*/seed_*/eval.csv" >/dev/null || return 0  # nothing evaluated yet
  "$PY" "$keep_runs" "$STUDY_ROOT/runs" "$RECORDS" >/dev/null
  local name
  for name in $(diverged_runs); do  # keep_runs keeps finished runs only: these go apart, for the plan's rule
    mkdir -p "$DIVERGED/$name"
    for f in config.json status.json eval.csv progress.csv; do
      [ -f "$STUDY_ROOT/runs/$name/$f" ] && cp -p "$STUDY_ROOT/runs/$name/$f" "$DIVERGED/$name/"
    done
  done
  local paths=("$STUDY_RECORDS")
  [ -d "$DIVERGED" ] && paths+=("$(dirname "$STUDY_RECORDS")/diverged")
  if [ -n "$(git -C "$REPO" status --porcelain -- "${paths[@]}")" ]; then
    git -C "$REPO" add -- "${paths[@]}"
    git -C "$REPO" commit -q -m "records: $STUDY_NAME, the finished runs so far ($(find "$RECORDS" -name status.json | wc -l) of $STUDY_RUNS)" \
      -- "${paths[@]}" || echo "study: could not commit the records now; the next pass will" >&2
  fi
}
mkdir -p "$STUDY_ROOT/runs"
# the sweep would resume a diverged run as it resumes a failed one: each is held locked while the sweep runs
keep
mkdir -p "$STUDY_ROOT/runs/_sweep/locks"
for name in $(diverged_runs); do
  exec {fd}>"$STUDY_ROOT/runs/_sweep/locks/${name//\//__}.lock"
  flock -n "$fd" || die "$name is locked by another process: is another study running?"
  echo "study: $name diverged; its records are kept apart and it is not trained again"
done
( while sleep 300; do keep || true; done ) &
keeper=$!
trap 'kill "$keeper" 2>/dev/null || true' EXIT
rc=0
"$STUDY_ROOT/code/.venv/bin/dpsac" sweep "$@" --out "$STUDY_ROOT/runs" || rc=$?
keep
exit "$rc"
