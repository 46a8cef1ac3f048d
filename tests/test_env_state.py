"""A MuJoCo task's state, saved mid-episode and put into a fresh instance, goes on exactly as the original."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest

from dpsac import ConfigError
from dpsac.env_state import get_state, set_state, unsavable

MUJOCO = sorted(k for k, s in gym.registry.items() if k.endswith("-v5") and "mujoco" in str(s.entry_point))


def _steps(env: gym.Env, acts: list[np.ndarray]) -> list[tuple[np.ndarray, float, bool, bool]]:
    return [tuple(env.step(a)[:4]) for a in acts]  # type: ignore[misc]


@pytest.mark.parametrize("env_id", MUJOCO)
def test_a_restored_task_goes_on_exactly(env_id: str) -> None:
    a, b = gym.make(env_id), gym.make(env_id)
    rng = np.random.default_rng(0)
    a.reset(seed=1)
    b.reset(seed=2)  # another episode, somewhere else: set_state must replace all of it
    low, high = a.action_space.low, a.action_space.high  # type: ignore[attr-defined]
    _steps(a, [rng.uniform(low, high) for _ in range(37)])
    _steps(b, [rng.uniform(low, high) for _ in range(5)])
    arrays, meta = get_state(a)
    acts = [rng.uniform(low, high) for _ in range(60)]
    expected = _steps(a, acts)
    set_state(b, arrays, meta)
    got = _steps(b, acts)
    for (o1, r1, te1, tr1), (o2, r2, te2, tr2) in zip(expected, got, strict=True):
        assert np.array_equal(o1, o2) and r1 == r2 and (te1, tr1) == (te2, tr2)
    assert meta["wrappers"]["TimeLimit"]["_elapsed_steps"] == 37
    assert b.get_wrapper_attr("_elapsed_steps") == 97


def test_the_generator_and_time_limit_come_back() -> None:
    a, b = gym.make("Hopper-v5", max_episode_steps=50), gym.make("Hopper-v5", max_episode_steps=50)
    a.reset(seed=3)
    b.reset(seed=4)
    for _ in range(45):
        a.step(np.zeros(3))
    set_state(b, *get_state(a))
    truncated = [b.step(np.zeros(3))[3] for _ in range(5)]
    assert truncated == [False] * 4 + [True]  # the limit counts on from 45
    assert np.array_equal(a.reset()[0], b.reset()[0])  # an unseeded reset draws from the restored generator


def test_what_cannot_be_saved_says_why() -> None:
    assert "not a Gymnasium MuJoCo task" in str(unsavable(gym.make("Pendulum-v1")))
    wrapped = gym.wrappers.NormalizeObservation(gym.make("Hopper-v5"))
    assert "its wrapper NormalizeObservation holds state" in str(unsavable(wrapped))
    assert unsavable(gym.make("Hopper-v5")) is None


def test_another_tasks_state_is_refused() -> None:
    hopper, walker = gym.make("Hopper-v5"), gym.make("Walker2d-v5")
    hopper.reset(seed=0)
    walker.reset(seed=0)
    with pytest.raises(ConfigError, match="the saved task state is 'HopperEnv'"):
        set_state(walker, *get_state(hopper))
