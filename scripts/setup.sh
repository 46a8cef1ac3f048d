#!/usr/bin/env bash
# Create .venv (if missing) and install into it exactly locks/dev.txt (every package, with hashes), then dpsac
# itself, editable, without touching the lock's versions. `pip install -e .` keeps pyproject.toml's ranges instead.
set -euo pipefail
cd "$(dirname "$0")/.."
PYTHON=${PYTHON:-python3}
"$PYTHON" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "dpsac needs Python >= 3.11")'
[ -x .venv/bin/python ] || "$PYTHON" -m venv .venv
export PIP_DISABLE_PIP_VERSION_CHECK=1
# --no-deps: the lock holds every package already, and what it lacks must fail here, not be resolved afresh
.venv/bin/python -m pip install -q --require-hashes --no-deps -r locks/dev.txt
.venv/bin/python -m pip install -q --no-deps --no-build-isolation -e .
.venv/bin/python -m pip check >/dev/null || { .venv/bin/python -m pip check; exit 1; }
# which lock this environment holds, for every run's config.json (dpsac.runs.lock)
cp locks/dev.txt .venv/dpsac-lock.txt
# `dpsac eval --video` renders offscreen, which on a CPU takes OSMesa, a system library: install it where this
# script can (root with apt-get, as in CI), and otherwise only say how; nothing but videos needs it.
if ! .venv/bin/python -c 'import ctypes.util, sys; sys.exit(ctypes.util.find_library("OSMesa") is None)'; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libosmesa6 >/dev/null 2>&1; } \
      || echo "setup: could not install libosmesa6; dpsac eval --video needs it on a CPU" >&2
  else
    echo "setup: dpsac eval --video on a CPU needs OSMesa: apt-get install libosmesa6 (Debian/Ubuntu)" >&2
  fi
fi
