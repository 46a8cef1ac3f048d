"""Test settings: CPU JAX, caches and MuJoCo's files inside pytest's temporary directory."""

from __future__ import annotations

import atexit
import os
import shutil
import tempfile

# Before JAX is imported by any test: tests run on the CPU, and the compilation cache lives in a temp dir
# that the process which made it removes at exit (pytest-xdist's workers inherit the variable, so they share
# the main process's directory and make none of their own).
os.environ.setdefault("JAX_PLATFORMS", "cpu")
if "DPSAC_CACHE_DIR" not in os.environ:
    os.environ["DPSAC_CACHE_DIR"] = tempfile.mkdtemp(prefix="dpsac-test-cache-")
    atexit.register(shutil.rmtree, os.environ["DPSAC_CACHE_DIR"], ignore_errors=True)
