"""Test settings: CPU JAX, caches and MuJoCo's files inside pytest's temporary directory."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

from dpsac.device import compilation_cache_path  # imports no JAX

# Before JAX is imported by any test: tests run on the CPU, and the compilation cache lives in a temp dir
# that the process which made it removes at exit (pytest-xdist's workers inherit the variable, so they share
# the main process's directory and make none of their own).
os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "DPSAC_CACHE_DIR" not in os.environ:
    os.environ["DPSAC_CACHE_DIR"] = tempfile.mkdtemp(prefix="dpsac-test-cache-")
    atexit.register(shutil.rmtree, os.environ["DPSAC_CACHE_DIR"], ignore_errors=True)
# Every program is cached, however fast its compile (a run caches those over 0.5 s only): the suite builds the
# same shapes again and again, in fresh agents, workers and subprocesses (test_agents.py alone took 2 min 49 s
# so, against 3 min 57 s). JAX reads these when imported, here and in every process a test starts.
os.environ.setdefault("JAX_COMPILATION_CACHE_DIR", str(compilation_cache_path()))
os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "0")
# One OpenMP thread per process: the suite runs a worker per core, and PyTorch's second thread (SB3's runs)
# spun on the other worker's core (test_sb3_resume.py: 42 s of CPU, 21 s with one thread)
os.environ.setdefault("OMP_NUM_THREADS", "1")
