"""Deterministic evaluation episodes on a separate environment."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
import numpy as np

from dpsac.episodes import play
from dpsac.runs.seeds import eval_seed

__all__ = ["EVAL_COLUMNS", "eval_row", "eval_seed", "run_episodes"]  # eval_seed: imported from here too

# eval.csv, one row per evaluation: dpsac's runs and Stable-Baselines3's (dpsac.peers.sb3) write the same rows
EVAL_COLUMNS = ["step", "return_mean", "return_std", "returns", "lengths", "wall_time"]


def eval_row(step: int, returns: list[float], lengths: list[int], wall_time: float) -> dict[str, Any]:
    """One eval.csv row; ``wall_time``: seconds of training so far, evaluations left out."""
    return {
        "step": step,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "returns": returns,
        "lengths": lengths,
        "wall_time": round(wall_time, 3),
    }


def run_episodes(
    act: Callable[[np.ndarray], np.ndarray], env: gym.Env, episodes: int, seed: int
) -> tuple[list[float], list[int]]:
    """Returns each episode's undiscounted return and length."""
    played = play(act, _itself, env, episodes, seed)
    return [ep.ret for ep in played], [ep.length for ep in played]


def _itself(act: np.ndarray) -> np.ndarray:
    """The decision is the action: evaluation acts as its policy says."""
    return act
