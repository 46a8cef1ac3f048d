#!/usr/bin/env bash
# The 1M Walker2d-v5 study's results, once its 10 runs are committed (docs/study/walker2d-1m/plan.md):
#   bash experiments/walker2d_1m_finish.sh
# 1. the study's page docs/study/walker2d-1m/README.md with its summary.json and figures (dpsac study report: its
#    hand-written part kept), and the 1M verdict's block of README.md;
# 2. the trained agents: each label's lower-median seed by its evaluation at 1M, into trained/1m/ with their page
#    docs/study/walker2d-1m/trained.md; the final policies are only under the study's root (~/walker1m/runs), and
#    one lost with its machine is trained again under ~/walker1m/retrain (kept, with its own score, where its
#    digits part from the record's: the page says so);
# 3. for the page's hand-written part, deciding nothing: the seeds a label that the observed spread needs for 80%
#    power at the paper's difference (+745), and whether each run's first 100,000 steps are the 100k study's run
#    of the same seed (only where both trained on one CPU kind), into docs/study/walker2d-1m/after.md.
# Stopped part-way (a session's end), `git add trained/1m && git commit` keeps the agents made, and running this
# again goes on from them.
# What stays to be written by hand: the page's part after its marker line (the paper's Table 2 row beside the
# verdict, the bias diagnostic through 1M in words, after.md's figures), the study's own S.D. in docs/cluster.md's
# Walker2d-v5 row, and mkdocs.yml: the page and trained.md in the navigation under Results, the report's other
# pages (table, aggregate, compare, bias) and after.md under not_in_nav.
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=${STUDY_ROOT:-$HOME/walker1m}
PLAN=docs/study/walker2d-1m/plan.toml
PAGE=docs/study/walker2d-1m
PY=.venv/bin/python
[ -x "$PY" ] || bash scripts/setup.sh
export DPSAC_CACHE_DIR=${DPSAC_CACHE_DIR:-$ROOT/cache} JAX_PLATFORMS=cpu
# first, as it refuses (naming a run not yet committed) before every run is: nothing after it is made before then
.venv/bin/dpsac study report "$PLAN" --out "$PAGE" --readme README.md
"$PY" experiments/make_trained.py "$PAGE/runs" --policies "$ROOT/runs" --retrain "$ROOT/retrain" --keep-unmatched \
  --out trained/1m --page "$PAGE/trained.md" \
  --about "on Walker2d-v5, SAC and DP-SAC after 1,000,000 steps of [the study at the paper's budget](README.md)"
sds=$("$PY" - "$PAGE/summary.json" <<'EOF'
import json
import sys

c = json.load(open(sys.argv[1]))["study"]["tasks"]["Walker2d-v5"]["comparison"]
print(c["b_stat"]["sd"], c["a_stat"]["sd"])  # SAC's, then DP-SAC's: power.py's --sd SD_BASE SD_VARIANT
EOF
)
{
  echo "# After the runs: power and reproducibility, deciding nothing"
  echo
  echo "Written by \`bash experiments/walker2d_1m_finish.sh\`."
  echo
  echo "## The seeds a label that the observed spread needs (S.D. SAC / DP-SAC: $sds)"
  echo
  echo '```'
  # shellcheck disable=SC2086  # two numbers
  "$PY" experiments/power.py --diff 745 --sd $sds --seeds 5 --need 0.8 --trials 1000
  echo '```'
  echo
  echo "## Each run's first 100,000 steps against the 100k study's run of the same seed"
  echo
  echo '```'
  "$PY" experiments/same_start.py "$PAGE/runs" docs/study/runs --steps 100000
  echo '```'
} >"$PAGE/after.md.tmp"
mv "$PAGE/after.md.tmp" "$PAGE/after.md"
echo "walker2d_1m_finish: done; commit $PAGE, trained/1m and README.md, and write the page's hand-written part"
