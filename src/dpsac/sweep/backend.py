"""What every backend implements: train the units it is given, and say how each of their runs ended."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Protocol

from dpsac.config import Config
from dpsac.sweep.unit import Outcome


class Runner(Protocol):
    """Where a sweep's units run (local worker processes, Ray tasks, Slurm jobs).

    ``train`` gets the units still to train (each a run, or a population of one configuration's seeds), trains
    each with ``unit.run_unit`` in a process of its own, reports each run's end through ``report`` as it comes,
    and returns one ``Outcome`` per run, in any order. A backend that only submits (Slurm without --wait)
    returns ``submitted``.
    """

    def train(self, units: Sequence[list[Config]], sweep_id: str, report: Callable[[str], None]) -> list[Outcome]: ...
