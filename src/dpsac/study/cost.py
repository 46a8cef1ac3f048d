"""What a study will cost, from rates measured on the runs already recorded: core-hours, and wall time for a
number of workers."""

from __future__ import annotations

import statistics
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

from dpsac.config import Config, ConfigError
from dpsac.report.load import read_config
from dpsac.runs.reading import read_status


@dataclass(frozen=True)
class Rate:
    """Seconds of training per step that updates, the median of ``n`` finished runs of one task and algorithm."""

    seconds: float
    n: int
    source: str  # what the rate was measured on: a run itself, its task's recorded runs, or its algorithm's


def measured_rates(roots: Iterable[Path]) -> dict[tuple[str, str], list[float]]:
    """Each (task, algo)'s finished runs under ``roots``: training seconds per updating step (status.json's
    train_time_s over its steps_with_updates), a damaged record skipped, since it only refines an estimate."""
    rates: dict[tuple[str, str], list[float]] = {}
    for root in roots:
        for status_path in sorted(root.glob("**/seed_*/status.json")):
            try:
                status, config = read_status(status_path), read_config(status_path.with_name("config.json"))
            except ConfigError:
                continue
            if not status or not config or status["state"] != "done":
                continue
            seconds, steps = status.get("train_time_s"), status.get("steps_with_updates")
            if isinstance(seconds, int | float) and isinstance(steps, int) and steps > 0 and seconds > 0:
                key = (config["config"]["env"], config["config"]["algo"])
                rates.setdefault(key, []).append(seconds / steps)
    return rates


def rate_for(cfg: Config, rates: dict[tuple[str, str], list[float]]) -> Rate | None:
    """The rate a run of ``cfg`` will train at: its task's and algorithm's, else its algorithm's on other tasks."""
    own = rates.get((cfg.env, cfg.algo))
    if own:
        return Rate(statistics.median(own), len(own), f"{cfg.env} {cfg.algo}'s recorded runs ({len(own)})")
    other = [r for (_, algo), rs in rates.items() if algo == cfg.algo for r in rs]
    if other:
        return Rate(statistics.median(other), len(other), f"{cfg.algo}'s recorded runs on other tasks ({len(other)})")
    return None


def updating_steps(cfg: Config, start: int = 0) -> int:
    """Steps from ``start`` to the budget that update (the warm-up does not)."""
    first = max(cfg.exploration_steps or 0, cfg.batch_size)
    return max(0, cfg.total_steps - max(first - 1, start))


def makespan(hours: Sequence[float], workers: int) -> float:
    """Wall hours for jobs taken in order by the first free of ``workers`` (as a local sweep does)."""
    free = [0.0] * workers
    for h in hours:
        i = free.index(min(free))
        free[i] += h
    return max(free, default=0.0)
