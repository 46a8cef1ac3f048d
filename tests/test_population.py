"""Population training: several seeds in one process, networks stacked, each writing its own run directory."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np
import pytest
from safetensors.numpy import load_file

from dpsac import Config, ConfigError, train
from dpsac.train import DivergenceError, episode_seed, train_population
from toy_envs import PointEnv

from helpers import read_rows, without

TESTS = Path(__file__).parent
# Hopper-v5 for real, small networks: the first 20 updates are logged in two windows of 10
POP: dict[str, Any] = dict(
    algo="dpsac",
    env="Hopper-v5",
    total_steps=400,
    exploration_steps=200,
    batch_size=64,
    hidden=(64, 64),
    eval_every=200,
    eval_episodes=1,
    log_every=10,
    checkpoint_every=200,
)
METRICS = ["critic_loss", "policy_loss", "alpha_loss", "alpha", "q", "entropy", "logp_1", "logp_2"]


def seed_dir(out: Path, seed: int) -> Path:
    return out / "Hopper-v5" / "dpsac" / f"seed_{seed}"


@pytest.fixture(scope="module")
def population(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """Seeds 0, 1 and 2 as one population, and seed 0 alone."""
    pop, alone = tmp_path_factory.mktemp("pop"), tmp_path_factory.mktemp("alone")
    dirs = train_population(Config(out=str(pop), **POP), [0, 1, 2], progress=False)
    assert dirs == [seed_dir(pop, s) for s in (0, 1, 2)]
    train(Config(out=str(alone), seed=0, **POP), progress=False)
    return pop, alone


def first_rows(run_dir: Path, n: int) -> list[dict[str, str]]:
    return [r for r in read_rows(run_dir / "progress.csv") if int(r["updates"]) > 0][:n]


# the population fixture (a population and a run alone, about 20 s) serves three tests: in CI's slow step, on
# one worker (xdist_group), so that it is built once
@pytest.mark.slow
@pytest.mark.xdist_group("population")
def test_a_seed_of_a_population_matches_the_seed_alone(population: tuple[Path, Path]) -> None:
    pop, alone = population
    # the same transitions: warm-up actions come from the seed's own generator, and the task is the same
    a, b = (load_file(str(seed_dir(d, 0) / "checkpoint" / "state.safetensors")) for d in (pop, alone))
    np.testing.assert_array_equal(a["buffer.obs"][:200], b["buffer.obs"][:200])
    # the same initial networks and the same first updates, to float rounding (stacked matmuls round differently)
    for row_p, row_a in zip(first_rows(seed_dir(pop, 0), 2), first_rows(seed_dir(alone, 0), 2), strict=True):
        assert row_p["step"] == row_a["step"]
        for m in METRICS:
            assert float(row_p[m]) == pytest.approx(float(row_a[m]), rel=1e-4, abs=1e-5), (row_p["step"], m)
    # and another seed of the population is a different run: the comparison above can fail
    other = first_rows(seed_dir(pop, 1), 1)[0]
    assert float(other["critic_loss"]) != pytest.approx(float(first_rows(seed_dir(pop, 0), 1)[0]["critic_loss"]))


@pytest.mark.slow
@pytest.mark.xdist_group("population")
def test_every_seed_writes_the_run_directory_a_run_alone_writes(population: tuple[Path, Path]) -> None:
    pop, alone = population
    expected = {p.name for p in seed_dir(alone, 0).iterdir() if not p.name.startswith("events.out")}
    for seed in (0, 1, 2):
        d = seed_dir(pop, seed)
        assert {p.name for p in d.iterdir() if not p.name.startswith("events.out")} == expected
        cfg = json.loads((d / "config.json").read_text())
        assert cfg["config"]["seed"] == seed and cfg["derived"]["population"] == [0, 1, 2]
        assert [int(r["step"]) for r in read_rows(d / "eval.csv")] == [200, 400]
        status = json.loads((d / "status.json").read_text())
        assert status["state"] == "done" and status["population"] == [0, 1, 2]
    # a population member's checkpoint is an ordinary run's: seed 2 resumes alone, on its own
    d = train(Config(out=str(pop), seed=2, **{**POP, "total_steps": 500}), resume=True, progress=False)
    assert [int(r["step"]) for r in read_rows(d / "eval.csv")] == [200, 400, 500]


def test_a_task_in_its_own_process_steps_bit_for_bit_as_in_the_trainers_thread() -> None:
    """--env-processes' task process: the same observations, rewards, ends and resets as the task stepped in this
    process, for the same actions, over many episodes."""
    from dpsac.envs import make_env
    from dpsac.train.task_process import TaskProcess

    local, _ = make_env("Hopper-v5", 3)
    remote = TaskProcess("Hopper-v5", 3)
    try:
        rng = np.random.default_rng(0)
        episode, ends = 0, 0
        got, _ = remote.reset(seed=episode_seed(3, episode))
        np.testing.assert_array_equal(got, local.reset(seed=episode_seed(3, episode))[0])
        for t in range(1_500):
            act = rng.uniform(-1, 1, 3).astype(np.float32)
            want = local.step(act)[:4]
            remote.send(act)
            obs, rew, terminated, truncated = remote.receive()
            np.testing.assert_array_equal(obs, want[0], err_msg=f"step {t}")
            assert (rew, terminated, truncated) == (float(want[1]), want[2], want[3]), t
            if terminated or truncated:
                episode, ends = episode + 1, ends + 1
                got, _ = remote.reset(seed=episode_seed(3, episode))
                np.testing.assert_array_equal(got, local.reset(seed=episode_seed(3, episode))[0])
        assert ends > 10  # the resets were compared too
    finally:
        remote.close()


@pytest.mark.slow
@pytest.mark.xdist_group("population")
def test_a_population_with_task_processes_trains_as_with_its_tasks_in_the_trainers_thread(
    population: tuple[Path, Path], tmp_path: Path
) -> None:
    """env_processes in the trainer: the same warm-up transitions bit for bit, and the same first updates to float
    rounding (the steps after them differ as two runs of one population may: float rounding grows in RL)."""
    pop, _ = population
    train_population(Config(out=str(tmp_path), env_processes=True, **POP), [0, 1, 2], progress=False)
    for seed in (0, 1, 2):
        a, b = (load_file(str(seed_dir(d, seed) / "checkpoint" / "state.safetensors")) for d in (pop, tmp_path))
        for k in ("buffer.obs", "buffer.act", "buffer.rew", "buffer.next_obs", "buffer.terminated"):
            np.testing.assert_array_equal(a[k][:200], b[k][:200], err_msg=f"seed {seed}: {k}")
        for row_p, row_q in zip(
            first_rows(seed_dir(pop, seed), 2), first_rows(seed_dir(tmp_path, seed), 2), strict=True
        ):
            assert row_p["step"] == row_q["step"]
            for m in METRICS:
                assert float(row_p[m]) == pytest.approx(float(row_q[m]), rel=1e-4, abs=1e-5), (seed, row_p["step"], m)
        episodes = [int(r["episodes"]) for r in read_rows(seed_dir(tmp_path, seed) / "progress.csv")]
        assert episodes[-1] > 1  # resets happened in the task's process too


def test_env_processes_refuses_what_cannot_reach_a_process_before_writing(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="env_processes: an instance cannot move to another process"):
        train(Config(out=str(tmp_path), env_processes=True, **POP), env=PointEnv(), progress=False)
    with pytest.raises(ConfigError, match=r"env_processes: a task.s process cannot receive it .*not a lambda"):
        train(Config(out=str(tmp_path), env_processes=True, **POP), env=lambda: PointEnv(), progress=False)
    assert not any(tmp_path.iterdir())


@pytest.mark.slow
def test_a_kill_between_two_seeds_checkpoints_resumes_both_at_the_older_step(tmp_path: Path) -> None:
    cfg = Config(out=str(tmp_path), **POP)
    train_population(cfg, [0, 1], progress=False)
    # as if killed while writing the step-400 checkpoints: seed 0 wrote its, seed 1 did not
    one = seed_dir(tmp_path, 1)
    shutil.rmtree(one / "checkpoint")
    (one / "checkpoint.prev").rename(one / "checkpoint")
    train_population(cfg, [0, 1], resume=True, progress=False)
    for seed in (0, 1):
        d = seed_dir(tmp_path, seed)
        assert [int(r["step"]) for r in read_rows(d / "eval.csv")] == [200, 400]  # step 400 again, not twice
        assert json.loads((d / "checkpoint" / "meta.json").read_text())["meta"]["step"] == 400
    # seeds whose checkpoints share no step cannot go on together: one clear error, nothing changed
    train(Config(out=str(tmp_path), seed=1, **{**POP, "total_steps": 800}), resume=True, progress=False)
    before = (seed_dir(tmp_path, 0) / "eval.csv").read_text()
    with pytest.raises(ConfigError, match=r"different steps \(seed 0: \[400, 400\], seed 1: \[800, 600\]\)"):
        train_population(Config(out=str(tmp_path), **{**POP, "total_steps": 900}), [0, 1], resume=True, progress=False)
    shutil.rmtree(one)
    with pytest.raises(ConfigError, match=r"seeds \[1\] have no run to resume"):
        train_population(cfg, [0, 1], resume=True, progress=False)
    assert (seed_dir(tmp_path, 0) / "eval.csv").read_text() == before


class _DivergesForSeed1(PointEnv):
    """Rewards turn NaN after 150 steps, in the training task of seed 1 only (known by its first reset seed)."""

    def __init__(self) -> None:
        super().__init__()
        self.doomed: bool | None = None
        self.steps_taken = 0

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict]:
        if self.doomed is None:
            self.doomed = seed == episode_seed(1, 0)
        return super().reset(seed=seed, options=options)

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict]:
        obs, rew, term, trunc, info = super().step(action)
        self.steps_taken += 1
        return obs, float("nan") if self.doomed and self.steps_taken > 150 else rew, term, trunc, info


@pytest.mark.slow
def test_a_diverging_seed_stops_alone(tmp_path: Path) -> None:
    cfg = Config(
        algo="sac",
        env="point",
        out=str(tmp_path),
        total_steps=400,
        exploration_steps=100,
        batch_size=32,
        hidden=(16, 16),
        eval_every=100,
        eval_episodes=1,
        log_every=50,
        checkpoint_every=100,
    )
    with pytest.raises(DivergenceError, match="seed_1"):
        train_population(cfg, [0, 1], env=lambda: gym.wrappers.TimeLimit(_DivergesForSeed1(), 50), progress=False)
    ok, bad = (tmp_path / "point" / "sac" / f"seed_{s}" for s in (0, 1))
    assert json.loads((ok / "status.json").read_text())["state"] == "done"
    assert [int(r["step"]) for r in read_rows(ok / "eval.csv")] == [100, 200, 300, 400]
    assert json.loads((bad / "status.json").read_text())["state"] == "diverged"
    assert (bad / "divergence.json").exists() and not (bad / "policy.json").exists()
    assert json.loads((bad / "checkpoint" / "meta.json").read_text())["meta"]["step"] < 200  # the last good one


@pytest.mark.slow
def test_train_seeds_on_the_command_line(tmp_path: Path) -> None:
    cmd = [sys.executable, "-m", "dpsac.cli", "train", "--algo", "td3", "--env", "toy_envs:ToyPoint-v0"]
    cmd += ["--total-steps", "300", "--exploration-steps", "100", "--batch-size", "32", "--hidden", "16", "16"]
    cmd += ["--eval-every", "300", "--eval-episodes", "1", "--out", str(tmp_path), "--no-progress", "-q"]
    done = subprocess.run([*cmd, "--seeds", "3", "4"], capture_output=True, text=True, timeout=300, cwd=TESTS)
    assert done.returncode == 0, done.stderr
    dirs = [tmp_path / "toy_envs_ToyPoint-v0" / "td3" / f"seed_{s}" for s in (3, 4)]
    assert done.stdout.split() == [str(d) for d in dirs]
    evals = [without(read_rows(d / "eval.csv"), "wall_time") for d in dirs]
    assert all(len(e) == 1 for e in evals) and evals[0] != evals[1]
    for seed in ("0", "1"):  # 0 is --seed's default, and still a clash when given
        clash = subprocess.run([*cmd, "--seed", seed, "--seeds", "3", "4"], capture_output=True, text=True, cwd=TESTS)
        assert clash.returncode == 2 and "conflict" in clash.stderr and len(clash.stderr.strip().splitlines()) == 1


@pytest.mark.slow  # a population and two runs alone, each its own compile (about 13 s)
def test_several_updates_per_step_in_a_population(tmp_path: Path) -> None:
    cfg = Config(
        algo="td3",
        env="toy_envs:ToyPoint-v0",
        out=str(tmp_path),
        total_steps=300,
        exploration_steps=100,
        batch_size=32,
        hidden=(16, 16),
        updates_per_step=3,
        eval_every=300,
        eval_episodes=1,
        log_every=50,
        checkpoint_every=300,
    )
    for d in train_population(cfg, [0, 1], progress=False):
        rows = read_rows(d / "progress.csv")
        # learning starts at step 100, three updates per step
        assert [int(r["updates"]) for r in rows] == [0, 3, 3 * 50, 3 * 50, 3 * 50, 3 * 50]
        assert all(np.isfinite(float(r["critic_loss"])) for r in rows[1:])
        meta = json.loads((d / "checkpoint" / "meta.json").read_text())["meta"]
        assert meta["step"] == 300
