"""Stable-Baselines3's runs checkpoint and resume as dpsac's do (``dpsac.peers.sb3``): everything SB3 holds comes back,
and two resumes of one checkpoint agree. (A real SB3 process stopped by SIGTERM and resumed: test_reliability.)"""

from __future__ import annotations

import json
import random
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch as th

from dpsac import Config, runs, train
from dpsac.agents import resolve
from dpsac.envs import make_env
from dpsac.peers.sb3_model import BUFFER_FIELDS, checkpoint_arrays, restore, sb3_model
from test_reliability import steps

from helpers import read_rows, without

TESTS = Path(__file__).parent
TINY: dict[str, Any] = dict(
    impl="sb3", env="Hopper-v5", total_steps=400, exploration_steps=100, batch_size=32, hidden=(16, 16),
    eval_every=100, eval_episodes=1, checkpoint_every=100,
)  # fmt: skip


def _state(model: Any) -> dict[str, np.ndarray]:
    """Every tensor of the model's state dicts and optimisers, and its buffer's filled part, by name."""
    arrays, _ = checkpoint_arrays(model)
    return {k: v for k, v in arrays.items() if not k.startswith("rng|")}


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_a_checkpoint_restores_everything_sb3_holds(algo: str, tmp_path: Path) -> None:
    cfg = resolve(Config(algo=algo, out=str(tmp_path), **TINY))  # type: ignore[arg-type]
    env, _ = make_env(cfg.env, cfg.seed)
    trained = sb3_model(cfg, env)
    trained.learn(total_timesteps=250)
    arrays, meta = checkpoint_arrays(trained)
    after = (np.random.random(4), th.rand(4), random.random(), trained.action_space.sample())
    want = _state(trained)
    # what a resume must bring back, all of it: networks, targets, optimisers, temperature, buffer
    assert any(k.startswith("policy|critic_target") for k in want) and any("optimizer|state" in k for k in want)
    assert ("var|log_ent_coef" in want) == (algo == "sac")
    assert want["buffer|observations"].shape[0] == 250

    fresh = sb3_model(cfg, make_env(cfg.env, cfg.seed)[0])
    first_layer = next(k for k in want if k.startswith("policy|actor.") and k.endswith("0.weight"))
    assert not np.array_equal(_state(fresh)[first_layer], want[first_layer])  # 250 steps of training apart
    runs.save_checkpoint(
        tmp_path, arrays, {"step": 250, "train_time": 0.0, "compile_s": None, **meta}
    )  # through the disk, as a resume reads it
    restore(fresh, *runs.load_checkpoint(tmp_path), 250)
    got = _state(fresh)
    assert got.keys() == want.keys()
    for k in want:
        assert got[k].shape == want[k].shape and got[k].dtype == want[k].dtype, k
        np.testing.assert_array_equal(got[k], want[k], err_msg=k)
    assert (fresh.num_timesteps, fresh._n_updates, fresh._episode_num) == (
        250,
        trained._n_updates,
        trained._episode_num,
    )
    assert fresh.replay_buffer.pos == 250 and not fresh.replay_buffer.full
    # the generators go on exactly where the checkpoint left them
    again = (np.random.random(4), th.rand(4), random.random(), fresh.action_space.sample())
    for a, b in zip(after, again, strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert set(BUFFER_FIELDS) == {k.removeprefix("buffer|") for k in want if k.startswith("buffer|")}


def test_two_resumes_of_one_sb3_checkpoint_give_the_same_evaluations(tmp_path: Path) -> None:
    first = train(Config(algo="sac", out=str(tmp_path / "a"), **{**TINY, "total_steps": 200}), progress=False)
    assert runs.checkpoint_steps(first) == [200, 100]  # every checkpoint_every steps, and at the end
    twin = tmp_path / "b" / first.relative_to(tmp_path / "a")
    shutil.copytree(first, twin)
    for root in ("a", "b"):
        train(Config(algo="sac", out=str(tmp_path / root), **TINY), resume=True, progress=False)
    assert steps(first / "eval.csv") == [100, 200, 300, 400]
    assert steps(first / "progress.csv") == [200, 400]  # the first run's last row, then the resumed run's
    assert without(read_rows(first / "eval.csv"), "wall_time") == without(read_rows(twin / "eval.csv"), "wall_time")
    status = json.loads((first / "status.json").read_text())
    assert (status["state"], status["step"]) == ("done", 400)
    assert json.loads((first / "config.json").read_text())["config"]["impl"] == "sb3"  # who trained it
