"""Task ids of every accepted form, and the spaces dpsac refuses."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dpsac import Config, ConfigError, train
from dpsac.envs import make_env
from toy_envs import PointEnv

from helpers import read_rows

TINY = dict(total_steps=300, exploration_steps=100, batch_size=32, hidden=(16, 16), eval_every=300, eval_episodes=1)


def test_mujoco_task_spaces_and_rescaling() -> None:
    env, spaces = make_env("Hopper-v5", seed=0)
    assert (spaces.obs_dim, spaces.act_dim) == (11, 3)
    env.reset(seed=0)
    env.step(np.ones(3, np.float32))  # in [-1, 1]: accepted as is


def test_actions_are_rescaled_to_the_task_bounds() -> None:
    env, spaces = make_env("toy_envs:PointEnv")
    assert spaces.act_low == (-2.0,) and spaces.act_high == (2.0,)
    env.reset(seed=0)
    env.step(np.array([1.0], np.float32))  # the agent's +1 is the task's +2: PointEnv asserts it is in bounds


@pytest.mark.parametrize("env_id", ["toy_envs:PointEnv", "toy_envs:ToyPoint-v0"])
def test_module_ids_train(env_id: str, tmp_path: Path) -> None:
    d = train(Config(algo="sac", env=env_id, out=str(tmp_path), **TINY), progress=False)  # type: ignore[arg-type]
    assert d == tmp_path / env_id.replace(":", "_") / "sac" / "seed_0"
    assert [r["step"] for r in read_rows(d / "eval.csv")] == ["300"]


@pytest.mark.parametrize(
    ("env_id", "message"),
    [
        ("toy_envs:UnboundedActionEnv", "action bounds are not finite"),
        ("toy_envs:MatrixActionEnv", "must be one-dimensional"),
        ("toy_envs:NoSuchThing", "registers no Gymnasium id 'NoSuchThing'"),
        ("FrozenLake-v1", "continuous Box action space"),
        ("Hoper-v5", "not a registered Gymnasium id"),
    ],
)
def test_refused_tasks(env_id: str, message: str) -> None:
    with pytest.raises(ConfigError, match=message):
        make_env(env_id)


def test_a_near_miss_is_suggested() -> None:
    with pytest.raises(ConfigError, match="did you mean Hopper-v5"):
        make_env("hopper-v3")


def test_an_env_factory_or_instance_instead_of_an_id(tmp_path: Path) -> None:
    made: list[PointEnv] = []

    def factory() -> PointEnv:
        made.append(PointEnv())
        return made[-1]

    cfg = Config(algo="sac", env="my-point", out=str(tmp_path), **TINY)  # type: ignore[arg-type]
    d = train(cfg, env=factory, progress=False)
    assert d == tmp_path / "my-point" / "sac" / "seed_0" and len(made) == 3  # a probe, training, evaluation
    assert [r["step"] for r in read_rows(d / "eval.csv")] == ["300"]
    d = train(cfg.replace(env="my-point-instance"), env=PointEnv(horizon=20), progress=False)
    assert read_rows(d / "eval.csv")[0]["lengths"] == "20"


def test_a_callback_sees_each_evaluation_and_can_stop_the_run(tmp_path: Path) -> None:
    seen: list[int] = []

    def stop_after_two(row: dict[str, Any]) -> bool:
        seen.append(int(row["step"]))
        assert Path(row["run_dir"]).is_dir() and len(row["returns"]) == 1
        return len(seen) < 2

    cfg = Config(algo="sac", env="toy_envs:PointEnv", out=str(tmp_path), **{**TINY, "eval_every": 100})  # type: ignore[arg-type]
    d = train(cfg, callbacks=[stop_after_two], progress=False)
    assert seen == [100, 200]
    status = json.loads((d / "status.json").read_text())
    assert status["state"] == "stopped" and status["step"] == 200
    assert (d / "policy.json").exists()
