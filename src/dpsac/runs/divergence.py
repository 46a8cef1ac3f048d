"""The divergence check of every trainer: the figures that stop a run where they became non-finite."""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping


class DivergenceError(RuntimeError):
    """A loss, Q-value, temperature or action became non-finite; the run stopped and wrote diagnostics."""


def non_finite(metrics: Mapping[str, float], sparse: Collection[str]) -> list[str]:
    """The metrics that stop a run: non-finite ones, but for the sparse metrics (NaN where they do not apply)."""
    return [k for k, v in metrics.items() if k not in sparse and not math.isfinite(v)]
