#!/usr/bin/env bash
# Refresh the locks in locks/ from pyproject.toml (and locks/records.txt, the versions the committed run
# records used). `uv` resolves them for Linux x86_64 without installing anything:
#   locks/dev.txt    CPython 3.11, dpsac[dev] and its build tools: what scripts/setup.sh, the tests and CI install
#   locks/cuda.txt   CPython 3.12, dpsac[cuda]: the GPU machine's runtime
# Run it after any change to the requirements; tests/test_lock.py fails until the locks agree with them.
set -euo pipefail
cd "$(dirname "$0")/.."
UV=${UV:-uv}
# where torch's CPU build (2.13.0+cpu, not on PyPI) is found: pip's find-links, else a folder holding its wheel
TORCH_WHEELS=${TORCH_WHEELS:-${PIP_FIND_LINKS:-/opt/wheels}}
command -v "$UV" >/dev/null || { echo "lock: needs uv (pip install uv)" >&2; exit 2; }
# the build backend and the installer are part of the environment too (given on stdin: no temporary path in the lock)
build_system() {
  python3 -c 'import tomllib; print("\n".join([*tomllib.load(open("pyproject.toml", "rb"))["build-system"]["requires"], "pip"]))'
}
digest=$(python3 scripts/lock_digest.py)
common=(--python-platform x86_64-unknown-linux-gnu --generate-hashes --no-header)
{
  echo "# dpsac's development lock: Linux x86_64, CPython 3.11, dpsac[dev]. Made by bash scripts/lock.sh; do not edit."
  echo "# requirements-sha256: $digest"
  build_system | "$UV" pip compile pyproject.toml - --extra dev -c locks/records.txt --python-version 3.11 \
    --find-links "$TORCH_WHEELS" "${common[@]}"
} > locks/dev.txt
{
  echo "# dpsac's GPU lock: Linux x86_64, CPython 3.12, dpsac[cuda]. Made by bash scripts/lock.sh; do not edit."
  echo "# requirements-sha256: $digest"
  grep -v '^torch==' locks/records.txt | "$UV" pip compile pyproject.toml --extra cuda -c - --python-version 3.12 \
    "${common[@]}"
} > locks/cuda.txt
echo "lock: locks/dev.txt ($(grep -c '^[a-z0-9]' locks/dev.txt) packages), locks/cuda.txt ($(grep -c '^[a-z0-9]' locks/cuda.txt) packages)"
