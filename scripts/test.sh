#!/usr/bin/env bash
# Set up, then lint, type-check and test: the fast suite, then the slow learning checks.
#   scripts/test.sh          everything (what CI runs)
#   scripts/test.sh --fast   lint, types and the fast suite only
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export JAX_PLATFORMS=cpu
# JAX's compilation cache and MuJoCo's files stay out of the working directory
export DPSAC_CACHE_DIR="${DPSAC_CACHE_DIR:-$(mktemp -d -t dpsac-cache-XXXXXX)}"
echo "== ruff"; .venv/bin/ruff check src tests benchmarks scripts
echo "== mypy"; .venv/bin/mypy
# two workers, each file on one of them (module fixtures are built once): the suite is compile-bound
echo "== fast tests"; .venv/bin/python -m pytest -m "not slow" -q --durations=10 -n 2 --dist loadfile
if [ "${1:-}" != "--fast" ]; then
  echo "== slow learning checks"; .venv/bin/python -m pytest -m slow -q --durations=0
fi
