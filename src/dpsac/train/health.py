"""The metric window (each seed's update metrics summed on the device between two log rows) and the check
that stops a seed whose figures became non-finite."""

from __future__ import annotations

import math
from collections.abc import Collection, Mapping
from typing import Any

import numpy as np

# {metric: (sums, counts)}, each [seeds, *metric shape]: what the update adds to and a log row averages
Window = dict[str, tuple[Any, Any]]


class DivergenceError(RuntimeError):
    """A loss, Q-value or temperature became non-finite; the run stopped and wrote diagnostics."""


def empty_window(shapes: Mapping[str, tuple[int, ...]], seeds: int) -> Window:
    import jax.numpy as jnp

    return {k: (jnp.zeros((seeds, *s), jnp.float32), jnp.zeros((seeds, *s), jnp.int32)) for k, s in shapes.items()}


def add_to_window(window: Window, metrics: Mapping[str, Any], sparse: Collection[str]) -> Window:
    """One update's metrics added to the window (traced inside the update): a sparse metric (TD3's policy loss,
    NaN on steps without an actor update) counts only where present; any other NaN stays NaN and stops the run."""
    import jax.numpy as jnp

    new = {}
    for k, v in metrics.items():
        present = ~jnp.isnan(v) if k in sparse else jnp.ones_like(v, bool)
        new[k] = (window[k][0] + jnp.where(present, v, 0.0), window[k][1] + present)
    return new


def window_means(window: Window, seeds: int) -> list[dict[str, float]]:
    """Each seed's metrics averaged over the window, a vector metric as one column per member (name_1, ...)."""
    sums = {k: (np.asarray(s), np.asarray(n)) for k, (s, n) in window.items()}
    out: list[dict[str, float]] = [{} for _ in range(seeds)]
    for k, (s, n) in sums.items():
        mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        for i, m in enumerate(mean):
            if m.shape == ():
                out[i][k] = float(m)
            else:
                out[i].update({f"{k}_{j + 1}": float(v) for j, v in enumerate(m)})
    return out


def non_finite(metrics: Mapping[str, float], sparse: Collection[str]) -> list[str]:
    """The metrics that stop a run: non-finite ones, but for the sparse metrics (NaN where they do not apply)."""
    return [k for k, v in metrics.items() if k not in sparse and not math.isfinite(v)]
