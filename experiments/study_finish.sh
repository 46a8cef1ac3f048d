#!/usr/bin/env bash
# The study's results, once its 80 runs are done (docs/study/plan.md), in the order they depend on each other:
#   bash experiments/study_finish.sh
# 1. the trained agents: each task's and label's median seed (the plan's addendum), and TD3's from the parity
#    runs, into trained/ with docs/trained.md and each task's video of its DP-SAC agent; a policy lost with the
#    machine that trained it is trained again under STUDY_ROOT/retrain (on another kind of CPU its digits part
#    from the record's: it is then kept as the seed trained again, with its own score, and the page says so);
# 2. the study's page, docs/study/README.md (dpsac study report: its hand-written part, with the paper's table and
#    the videos, kept), and the verdicts' block of README.md;
# 3. each seed's value at 50k and 100k (docs/study/at-steps), and by the plan's last addendum the earlier findings
#    held against the study (docs/study/earlier.md).
# Stopped part-way (a session's end), `git add trained && git commit` keeps the agents made so far, retrained ones
# included, and running this again goes on from them.
# What stays to be written by hand: the page's part after its marker line (what the earlier findings' table says,
# in words, with a link to it), and the README's animation.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${STUDY_ROOT:-$HOME/study}
PY=.venv/bin/python
[ -x "$PY" ] || bash scripts/setup.sh
# the finished runs, and those the trainer stopped as diverged (kept apart by experiments/study.sh: results too)
# (grep fails where no file matches, as where nothing diverged: under pipefail that alone would end the script)
done_runs=$( (grep -l '"state": "done"' docs/study/runs/*/*/seed_*/status.json 2>/dev/null || true) | wc -l)
diverged=$( (grep -l '"state": "diverged"' docs/study/diverged/*/*/seed_*/status.json 2>/dev/null || true) | wc -l)
[ $((done_runs + diverged)) -eq 80 ] || {
  echo "study_finish: $done_runs of 80 runs are done and $diverged diverged; bash experiments/study.sh goes on" >&2
  exit 1
}
export DPSAC_CACHE_DIR=${DPSAC_CACHE_DIR:-$ROOT/cache} JAX_PLATFORMS=cpu
"$PY" experiments/make_trained.py docs/study/runs docs/parity/runs:td3 --policies "$ROOT/runs" --retrain "$ROOT/retrain" \
  --keep-unmatched --out trained --page docs/trained.md --videos docs/img/agents --gif HalfCheetah-v5
.venv/bin/dpsac study report docs/study/plan.toml --out docs/study --readme README.md
.venv/bin/dpsac report docs/study/runs --out docs/study/at-steps --budgets 50000 100000 --compare dpsac:sac
"$PY" experiments/earlier_findings.py
