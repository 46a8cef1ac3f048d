"""Small Gymnasium tasks defined outside Gymnasium, to test 'module:Class' and 'module:EnvId' ids."""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np


class PointEnv(gym.Env[np.ndarray, np.ndarray]):
    """Move a point on a line towards 0; actions in [-2, 2] (not [-1, 1], to exercise the rescaling)."""

    observation_space = gym.spaces.Box(-10.0, 10.0, (1,), np.float32)
    action_space = gym.spaces.Box(-2.0, 2.0, (1,), np.float32)

    def __init__(self, horizon: int = 50) -> None:
        self.horizon = horizon
        self.x = np.zeros(1, np.float32)
        self.t = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        super().reset(seed=seed)
        self.x = self.np_random.uniform(-5.0, 5.0, 1).astype(np.float32)
        self.t = 0
        return self.x.copy(), {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        assert self.action_space.contains(np.asarray(action, np.float32)), action
        self.x = np.clip(self.x + 0.5 * np.asarray(action, np.float32), -10.0, 10.0).astype(np.float32)
        self.t += 1
        return self.x.copy(), -float(abs(self.x[0])), False, self.t >= self.horizon, {}


class UnboundedActionEnv(PointEnv):
    action_space = gym.spaces.Box(-np.inf, np.inf, (1,), np.float32)


class MatrixActionEnv(PointEnv):
    action_space = gym.spaces.Box(-1.0, 1.0, (2, 2), np.float32)


gym.register(id="ToyPoint-v0", entry_point="toy_envs:PointEnv", max_episode_steps=50)


class NaNRewardEnv(PointEnv):
    """Rewards turn NaN after 150 steps of an instance: a diverging run, for the divergence check."""

    steps_taken = 0

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, rew, term, trunc, info = super().step(action)
        self.steps_taken += 1
        return obs, (float("nan") if self.steps_taken > 150 else rew), term, trunc, info


class ConstantRewardEnv(PointEnv):
    """Reward 1 at every step, never terminated, truncated at the horizon: the discounted return from step t of
    an episode of T steps is (1 - gamma^(T - t)) / (1 - gamma), known exactly."""

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, _, term, trunc, info = super().step(action)
        return obs, 1.0, term, trunc, info
