"""Throughput, side by side: dpsac's SAC, DP-SAC and TD3 against Stable-Baselines3 and SBX, in one invocation.

The command (command.py: its options, then each measurement in turn, each in a fresh process: worker.py) and the
public harness that the scripts of benchmarks/ time with (harness.py: fixtures, timing, FLOP floors).
"""

from __future__ import annotations

from dpsac.bench.command import add_arguments, main, run
from dpsac.bench.harness import (
    BATCH,
    HIDDEN,
    matmul_peak,
    median_range,
    random_batch,
    time_update,
    update_fixture,
    update_flops,
)

# the harness that the scripts of benchmarks/ time with, and the command
__all__ = [
    "BATCH",
    "HIDDEN",
    "add_arguments",
    "main",
    "matmul_peak",
    "median_range",
    "random_batch",
    "run",
    "time_update",
    "update_fixture",
    "update_flops",
]
