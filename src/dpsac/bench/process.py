"""Each measurement of ``dpsac bench`` in a fresh process (``python -m dpsac.bench --worker KIND ARGS...``): thread
settings take effect only before JAX or PyTorch start. Both sides of it: starting a worker and its JSON line
back, and the worker's own settings, read from the environment the starter gave it."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from typing import Any, cast

from dpsac.config import Device
from dpsac.device import configure_threads, pin_to_cores


def run_worker(
    args: list[str],
    threads: int,
    device: str = "cpu",
    core: int | None = None,
    timeout: float = 3_600,
) -> dict[str, Any] | str:
    """One benchmark in a fresh process (thread settings take effect only before JAX/PyTorch start).

    ``core``: confine the process to that one core, as a sweep confines each of its runs.
    """
    env = {**os.environ, "DPSAC_BENCH_THREADS": str(threads), "DPSAC_BENCH_DEVICE": device}
    if core is not None:
        env["DPSAC_BENCH_CORE"] = str(core)
    if device == "cpu":
        env["JAX_PLATFORMS"] = "cpu"
    proc = subprocess.run(
        [sys.executable, "-m", "dpsac.bench", "--worker", *args],
        capture_output=True,
        text=True,
        env=env,
        timeout=timeout,
    )
    if proc.returncode != 0:
        tail = (proc.stderr.strip().splitlines() or ["(no output)"])[-1]
        return f"failed: {tail}"
    result: dict[str, Any] = json.loads(proc.stdout.strip().splitlines()[-1])
    return result


def start_worker() -> None:
    """In the worker, before JAX or PyTorch start: its core, its threads and (for the CPU) its platform."""
    if "DPSAC_BENCH_CORE" in os.environ:
        pin_to_cores({int(os.environ["DPSAC_BENCH_CORE"])})
    xla_threads(int(os.environ.get("DPSAC_BENCH_THREADS", "0")) or 1, os.environ.get("DPSAC_BENCH_DEVICE", "cpu"))


def xla_threads(threads: int, device: str) -> None:
    """Thread (and, for the CPU, platform) settings for a fresh process, before JAX or PyTorch start."""
    configure_threads(threads, cast(Device, device))
