"""A lane: one seed of a population, with its task, random streams and current episode."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from dpsac import env_state, runs
from dpsac.buffer import Transition
from dpsac.config import Config, ConfigError
from dpsac.envs import EnvSource, make_env
from dpsac.runs import episode_seed
from dpsac.train.task_process import TaskProcess


def stack(arrays: list[np.ndarray]) -> np.ndarray:
    """The seeds' arrays along a new leading axis; one seed's is a view, not a copy."""
    return arrays[0][None] if len(arrays) == 1 else np.stack(arrays)


class Lane:
    """One seed of the population: its task, random streams and episode, and the recorder of its run (its replay
    buffer is the population's ``Buffers``)."""

    record: runs.Recorder

    def __init__(self, cfg: Config, run_dir: Path, source: EnvSource) -> None:
        self.cfg, self.run_dir = cfg, run_dir
        self.task: gym.Env | TaskProcess
        if cfg.env_processes:
            self.task = TaskProcess(source, cfg.seed)  # the training task; evaluation stays in this process
            self.eval_env, self.spaces = make_env(source)
        else:
            self.task, self.spaces = make_env(source, cfg.seed)
            # an instance serves training; evaluation gets its own copy, so episodes do not interleave
            self.eval_env, _ = make_env(copy.deepcopy(self.task.unwrapped) if isinstance(source, gym.Env) else source)
        self.act = np.zeros(0, np.float32)  # the action sent, until its outcome is received
        self.warmup_rng = np.random.Generator(np.random.PCG64([cfg.seed, 1]))  # uniform warm-up actions
        self.episode = 0  # training episodes started
        self.resumed_episode = False  # a resume put the task back mid-episode: the loop does not reset it
        self.resume_note = ""  # why a resume could not, said once it has succeeded
        self.last_eval: float | None = None
        self.diverged = False  # stopped with divergence.json; the other seeds of a population go on
        self.divergence = ""  # why, for the DivergenceError the run ends with
        self.obs = np.zeros(0, np.float32)
        self.ep_return, self.ep_length = 0.0, 0
        self.window_returns: list[float] = []
        self.window_lengths: list[int] = []
        # why the task's state cannot be checkpointed (a resume then starts a fresh episode), or None
        self.unsavable = self.task.unsavable() if isinstance(self.task, TaskProcess) else env_state.unsavable(self.task)

    def warmup_action(self) -> np.ndarray:
        """A uniform action in [-1, 1], as every step of the warm-up takes."""
        return self.warmup_rng.uniform(-1.0, 1.0, self.spaces.act_dim).astype(np.float32)

    def reset(self) -> None:
        obs, _ = self.task.reset(seed=episode_seed(self.cfg.seed, self.episode))
        self.obs = np.asarray(obs)
        self.ep_return, self.ep_length = 0.0, 0

    def send(self, act: np.ndarray) -> None:
        """Start the step with ``act``: in the task's own process it runs while the other seeds' do."""
        self.act = act
        if isinstance(self.task, TaskProcess):
            self.task.send(act)

    def receive(self) -> Transition:
        """Finish the step: its transition (for the replay buffer), and the next episode started where this one
        ended."""
        act = self.act
        if isinstance(self.task, TaskProcess):
            next_obs, rew, terminated, truncated = self.task.receive()
        else:
            next_obs, rew, terminated, truncated, _ = self.task.step(act)
        transition = {
            "obs": self.obs,
            "act": act,
            "rew": float(rew) * self.cfg.reward_scale,
            "next_obs": np.array(next_obs, np.float32),  # a copy: a task may reuse its array at the reset below
            "terminated": bool(terminated),
        }
        self.ep_return += float(rew)
        self.ep_length += 1
        self.obs = np.asarray(next_obs)
        if terminated or truncated:
            self.window_returns.append(self.ep_return)
            self.window_lengths.append(self.ep_length)
            self.episode += 1
            self.reset()
        return transition

    def episode_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """The episode under way, for a checkpoint: the task's state, its observation, the return and length so
        far and the progress window's finished episodes."""
        arrays, meta = self.task.get_state() if isinstance(self.task, TaskProcess) else env_state.get_state(self.task)
        arrays = {**arrays, "obs": self.obs}
        meta = {
            "task": meta,
            "ep_return": self.ep_return,
            "ep_length": self.ep_length,
            "window_returns": self.window_returns,
            "window_lengths": self.window_lengths,
        }
        return arrays, meta

    def restore_episode(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Go on with the episode ``episode_state`` saved (``reset`` is then not called)."""
        state = {k: v for k, v in arrays.items() if k != "obs"}
        if isinstance(self.task, TaskProcess):
            try:
                self.task.set_state(state, meta["task"])
            except RuntimeError as e:
                raise ConfigError(str(e).removeprefix("the task's process failed: ")) from None
        else:
            env_state.set_state(self.task, state, meta["task"])
        self.obs = np.asarray(arrays["obs"])
        self.ep_return, self.ep_length = float(meta["ep_return"]), int(meta["ep_length"])
        self.window_returns = [float(r) for r in meta["window_returns"]]
        self.window_lengths = [int(n) for n in meta["window_lengths"]]

    def close(self) -> None:
        self.task.close()
        self.eval_env.close()
