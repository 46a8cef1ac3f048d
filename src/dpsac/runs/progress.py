"""progress.csv's row, the same for every trainer: where training stands, its speed over the window since the
last row, the training episodes that ended in it, and the means of its update metrics."""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

HEAD = ("step", "wall_time", "sps", "updates", "episodes", "train_return", "train_length")


def metric_columns(name: str, shape: tuple[int, ...]) -> list[str]:
    """A metric's columns: a vector metric (one value per member) has one column per member, name_1, name_2, ..."""
    return [name] if shape == () else [f"{name}_{i + 1}" for i in range(shape[0])]


def progress_columns(metrics: Mapping[str, tuple[int, ...]]) -> list[str]:
    """progress.csv's columns for update metrics of these shapes: ``HEAD``, then each metric's."""
    return [*HEAD, *(c for k, shape in metrics.items() for c in metric_columns(k, shape))]


def speed(steps: int, seconds: float) -> float | None:
    """Environment steps per second of training time over a window (None where no training time passed)."""
    return steps / seconds if seconds > 0 else None


@dataclasses.dataclass(frozen=True)
class WindowSummary:
    """What one seed's window since the last progress row comes to."""

    sps: float | None  # environment steps a second of training time over the window (``speed``)
    updates: int  # gradient updates in the window
    episodes: int  # training episodes started so far
    returns: Sequence[float]  # of the training episodes that ended in the window
    lengths: Sequence[int]
    metrics: Mapping[str, float]  # the update metrics' means over the window, in progress.csv's columns


def progress_row(step: int, train_time: float, w: WindowSummary) -> dict[str, Any]:
    """One row: where training stands (``step``, ``train_time``) and what its window came to."""
    return {
        "step": step,
        "wall_time": round(train_time, 3),
        "sps": "" if w.sps is None else round(w.sps, 2),
        "updates": w.updates,
        "episodes": w.episodes,
        "train_return": float(np.mean(w.returns)) if w.returns else "",
        "train_length": float(np.mean(w.lengths)) if w.lengths else "",
        **w.metrics,
    }
