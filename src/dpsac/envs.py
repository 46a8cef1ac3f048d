"""Environments: make a Gymnasium task, check its spaces, present actions in [-1, 1]."""

from __future__ import annotations

import importlib
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from dpsac.config import ConfigError

log = logging.getLogger(__name__)


def _route_mujoco_warnings() -> None:
    # MuJoCo's default warning handler appends to MUJOCO_LOG.TXT in the working directory; send its
    # warnings to logging instead, so a run leaves no file behind. (Model-compiler deprecation notes of
    # Gymnasium's own XML files arrive here at every env creation: debug level keeps them out of sight.)
    try:
        import mujoco
    except ImportError:  # a non-MuJoCo task needs no MuJoCo
        return
    mujoco.set_mju_user_warning(lambda msg: log.debug("MuJoCo: %s", msg))


_route_mujoco_warnings()


@dataclass(frozen=True)
class Spaces:
    """What the agent needs to know of a task: flat observation and action sizes, action bounds."""

    obs_dim: int
    act_dim: int
    act_low: tuple[float, ...]
    act_high: tuple[float, ...]

    def to_dict(self) -> dict[str, Any]:
        return {
            "obs_dim": self.obs_dim,
            "act_dim": self.act_dim,
            "act_low": list(self.act_low),
            "act_high": list(self.act_high),
        }


def task_from_file(env_id: object, origin: str) -> str:
    """A task id read from a file (a policy's description, a run's config): a registered Gymnasium id alone.

    'module:Name' would import the module the file names, so a file that ships code beside it would run it;
    such a task is given by the user, on the command line, never taken from the file.
    """
    if not (isinstance(env_id, str) and env_id):
        raise ConfigError(f"{origin} names no task (env={env_id!r}): give one with --env")
    if ":" in env_id:
        module = env_id.partition(":")[0]
        raise ConfigError(
            f"{origin} names env={env_id!r}, a task made by importing the module {module!r}; dpsac imports "
            f"nothing that a file names: if you trust that module, give the task yourself with --env {env_id}"
        )
    return env_id


def _make_raw(env_id: str, **kwargs: Any) -> gym.Env:
    """``gym.make`` with clear errors; accepts 'module:EnvId' (import, then make) and 'module:Class'."""
    if ":" in env_id:
        module_name, _, name = env_id.partition(":")
        try:
            module = importlib.import_module(module_name)
        except ImportError as e:
            raise ConfigError(f"env={env_id!r} is invalid: cannot import module {module_name!r} ({e})") from e
        if name not in gym.registry:
            cls = getattr(module, name, None)
            if isinstance(cls, type) and issubclass(cls, gym.Env):
                return gym.make(gym.envs.registration.EnvSpec(id=name, entry_point=cls), **kwargs)  # type: ignore[arg-type]
            raise ConfigError(
                f"env={env_id!r} is invalid: module {module_name!r} registers no Gymnasium id {name!r} "
                f"and has no gymnasium.Env class of that name"
            )
        env_id = name
    if env_id not in gym.registry:
        close = [k for k in gym.registry if k.lower().split("-v")[0] == env_id.lower().split("-v")[0]]
        hint = f" (did you mean {', '.join(sorted(close, reverse=True)[:4])}?)" if close else ""
        raise ConfigError(
            f"env={env_id!r} is invalid: not a registered Gymnasium id{hint}; "
            "give a registered id such as Hopper-v5, or 'module:EnvId' to register it by import"
        )
    try:
        return gym.make(env_id, **kwargs)
    except gym.error.DependencyNotInstalled as e:
        raise ConfigError(f"env={env_id!r} cannot be made: {e}") from e


def check_spaces(env_id: str, env: gym.Env) -> Spaces:
    act, obs = env.action_space, env.observation_space
    if not isinstance(act, gym.spaces.Box):
        raise ConfigError(
            f"env={env_id!r} is invalid: its action space is {act}, and dpsac needs a continuous Box action space"
        )
    if len(act.shape) != 1:
        raise ConfigError(f"env={env_id!r} is invalid: action shape {act.shape}; must be one-dimensional")
    if not (np.all(np.isfinite(act.low)) and np.all(np.isfinite(act.high))):
        raise ConfigError(
            f"env={env_id!r} is invalid: its action bounds are not finite ({act.low}..{act.high}); "
            "a squashed policy needs finite bounds"
        )
    if not isinstance(obs, gym.spaces.Box) or len(obs.shape) != 1:
        raise ConfigError(
            f"env={env_id!r} is invalid: observation space {obs}; must be a one-dimensional Box "
            "(flatten it with a wrapper first)"
        )
    return Spaces(
        obs_dim=int(obs.shape[0]),
        act_dim=int(act.shape[0]),
        act_low=tuple(float(x) for x in act.low),
        act_high=tuple(float(x) for x in act.high),
    )


EnvFactory = Callable[[], gym.Env]
EnvSource = str | gym.Env | EnvFactory


def make_env(source: EnvSource, seed: int | None = None, **kwargs: Any) -> tuple[gym.Env, Spaces]:
    """Make the task with actions rescaled to [-1, 1] (the range of the tanh-squashed policy).

    ``source`` is a Gymnasium id, an environment factory (called once per environment needed), or an
    environment instance (used as it is; a second one is a deep copy). ``seed`` seeds the action space
    only; the caller seeds episodes through ``reset(seed=...)``.
    """
    if isinstance(source, str):
        name, env = source, _make_raw(source, **kwargs)
    elif isinstance(source, gym.Env):
        name, env = repr(source), source
    elif callable(source):
        env = source()
        name = repr(env)
        if not isinstance(env, gym.Env):
            raise ConfigError(f"env factory {source!r} returned {type(env).__name__}, not a gymnasium.Env")
    else:
        raise ConfigError(f"env={source!r} is invalid: must be a Gymnasium id, a gymnasium.Env or a factory")
    spaces = check_spaces(name, env)
    box = env.action_space
    assert isinstance(box, gym.spaces.Box)
    if not (np.allclose(box.low, -1.0) and np.allclose(box.high, 1.0)):
        env = gym.wrappers.RescaleAction(env, min_action=np.float32(-1.0), max_action=np.float32(1.0))
    if seed is not None:
        env.action_space.seed(seed)
    return env, spaces


def max_episode_steps(env: gym.Env) -> int | None:
    spec = env.spec
    steps = spec.max_episode_steps if spec is not None else None
    return steps if steps is not None and not math.isinf(steps) else None
