"""Training: ``train`` for one run, ``train_population`` for several seeds in one process (``start.py``), by
dpsac's own ``Trainer`` (``loop.py``) or the peer that ``cfg.impl`` names.

JAX is imported only once a run starts, so that ``--device`` and ``--threads`` can configure it first.
"""

from __future__ import annotations

from dpsac.config import ConfigError
from dpsac.evaluate import EVAL_COLUMNS
from dpsac.runs import DivergenceError, Interrupted, episode_seed
from dpsac.train.loop import EvalCallback, Trainer
from dpsac.train.start import implementation, train, train_population

__all__ = [
    "EVAL_COLUMNS",
    "ConfigError",
    "DivergenceError",
    "EvalCallback",
    "Interrupted",
    "Trainer",
    "episode_seed",
    "implementation",
    "train",
    "train_population",
]
