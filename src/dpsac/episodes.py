"""Episodes of a policy on an environment: the one loop that evaluation and the bias diagnostic both step."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Generic, TypeVar

import gymnasium as gym
import numpy as np

from dpsac.envs import max_episode_steps

# Without a time limit on the task, an episode stops here.
FALLBACK_MAX_STEPS = 1_000

D = TypeVar("D")  # what the policy decides at a step: an action, or the bias diagnostic's whole Probe


@dataclass
class Played(Generic[D]):
    """One episode as it was played: each step's decision and the reward that followed it."""

    decisions: list[D] = field(default_factory=list)
    rewards: list[float] = field(default_factory=list)
    ret: float = 0.0  # the undiscounted return, summed step by step as the rewards came
    truncated: bool = False  # a time limit ended it (the task's, or FALLBACK_MAX_STEPS), not a termination

    @property
    def length(self) -> int:
        return len(self.rewards)


def play(
    decide: Callable[[np.ndarray], D], action: Callable[[D], np.ndarray], env: gym.Env, episodes: int, seed: int
) -> list[Played[D]]:
    """``episodes`` episodes, each step taking ``action(decide(obs))``.

    The first episode starts from ``env.reset(seed=seed)`` and each later one from the environment's own stream,
    so that every call with the same seed plays the same initial states. An episode ends at a termination, or
    truncated at the task's time limit (``FALLBACK_MAX_STEPS`` where it has none).
    """
    limit = max_episode_steps(env) or FALLBACK_MAX_STEPS
    played: list[Played[D]] = []
    obs, _ = env.reset(seed=seed)
    for i in range(episodes):
        if i > 0:
            obs, _ = env.reset()
        ep: Played[D] = Played()
        while True:
            d = decide(np.asarray(obs))
            obs, rew, terminated, truncated, _ = env.step(action(d))
            ep.decisions.append(d)
            ep.rewards.append(float(rew))
            ep.ret += float(rew)
            if terminated:
                break
            if truncated or ep.length >= limit:
                ep.truncated = True
                break
        played.append(ep)
    return played
