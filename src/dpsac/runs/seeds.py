"""The seeds of a run's training episodes, the same for every trainer."""

from __future__ import annotations

import numpy as np


def episode_seed(seed: int, episode: int) -> int:
    """Each training episode's reset seed: a resumed run's fresh episode is as reproducible as any other."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])
