"""The seeds of a run's episodes, training and evaluation, the same for every trainer."""

from __future__ import annotations

import numpy as np


def episode_seed(seed: int, episode: int) -> int:
    """Each training episode's reset seed: a resumed run's fresh episode is as reproducible as any other."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def eval_seed(seed: int) -> int:
    """The evaluation environment's seed: derived from the run's seed, apart from the training stream.

    Every evaluation starts from it, so all evaluations of a run see the same initial states
    (common random numbers: differences between evaluations come from the policy alone).
    """
    return int(np.random.SeedSequence([seed, 0xE7A1]).generate_state(1)[0])
