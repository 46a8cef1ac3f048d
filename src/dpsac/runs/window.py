"""The metric window: each seed's update metrics summed between two progress rows, and their means for the row."""

from __future__ import annotations

from collections.abc import Collection, Mapping
from typing import Any

import numpy as np

from dpsac.runs.progress import metric_columns

# {metric: (sums, counts)}, each [seeds, *metric shape]: what the updates add to and a progress row averages
Window = dict[str, tuple[Any, Any]]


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


def add_means_to_window(window: Window, metrics: Mapping[str, float], n: int) -> None:
    """Means over ``n`` updates (a peer's logger holds no more) added to a one-seed window, in place.

    On the host in float64, as the peer logged them; ``add_to_window`` is traced JAX in float32."""
    for k, v in metrics.items():
        sums, counts = window.get(k, (np.zeros(1), np.zeros(1, np.int64)))
        window[k] = (sums + n * v, counts + n)


def window_means(window: Window, seeds: int) -> list[dict[str, float]]:
    """Each seed's metrics averaged over the window, in progress.csv's columns (``metric_columns``)."""
    sums = {k: (np.asarray(s), np.asarray(n)) for k, (s, n) in window.items()}
    out: list[dict[str, float]] = [{} for _ in range(seeds)]
    for k, (s, n) in sums.items():
        mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
        for i, m in enumerate(mean):
            out[i].update(zip(metric_columns(k, m.shape), map(float, m.reshape(-1)), strict=True))
    return out
