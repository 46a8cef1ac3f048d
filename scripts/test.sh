#!/usr/bin/env bash
# Set up, then lint, type-check, build the documentation site and test: the fast suite, then the slow checks.
#   scripts/test.sh          everything (what CI runs)
#   scripts/test.sh --fast   lint, types, the site and the fast suite only
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
export JAX_PLATFORMS=cpu
# JAX's compilation cache and MuJoCo's files stay out of the working directory, in a temporary directory
# removed at exit (unless the caller gave its own)
if [ -z "${DPSAC_CACHE_DIR:-}" ]; then
  DPSAC_CACHE_DIR="$(mktemp -d -t dpsac-cache-XXXXXX)"
  trap 'rm -rf "$DPSAC_CACHE_DIR"' EXIT
fi
export DPSAC_CACHE_DIR
echo "== ruff"; .venv/bin/ruff check src tests benchmarks scripts experiments && .venv/bin/ruff format --check src tests benchmarks scripts experiments
echo "== mypy"; .venv/bin/mypy
# the documentation site, built where it leaves nothing in the work tree: a warning or a broken link fails it
# (not --quiet: it hides the warnings, and --strict then passes)
site="$(mktemp -d -t dpsac-site-XXXXXX)"
echo "== docs"; NO_MKDOCS_2_WARNING=1 .venv/bin/mkdocs build --strict --site-dir "$site"; rm -rf "$site"
# two workers, each file on one of them (module fixtures are built once): the suite is compile-bound
echo "== fast tests"; .venv/bin/python -m pytest -m "not slow" -q --durations=10 -n 2 --dist loadfile
if [ "${1:-}" != "--fast" ]; then
  # two workers here too, each taking the next test as it frees (the six Pendulum checks, 1-3 minutes each,
  # were all on one worker when each file had one, the critical path of the step); the tests that start a
  # local Slurm or Ray stay together on one worker (xdist_group), so that no two clusters start at once, and
  # so do those of one costly module fixture, so that it is built once
  echo "== slow learning checks"; .venv/bin/python -m pytest -m slow -q --durations=0 -n 2 --dist loadgroup
fi
