"""A task's state, saved and restored, so that a resumed run goes on with its interrupted episode.

For Gymnasium's MuJoCo tasks: the simulator's integration state (``mj_getState`` with ``mjSTATE_INTEGRATION``:
time, positions, velocities, actuators, controls, applied forces, warm start), the body positions the task reads
before it steps (Ant-v5's x velocity, Reacher's distance are computed from them), the task's random generator
and the time limit's elapsed steps. Any other task, or a wrapper whose state dpsac cannot read, is not savable
(``unsavable`` says why): its run resumes in a fresh episode, as before.
"""

from __future__ import annotations

from typing import Any

import gymnasium as gym
import numpy as np

from dpsac.config import ConfigError

# Wrappers whose whole state dpsac knows: the time limit's step count, and flags that are set once an episode
# has begun (they change checks and warnings, never a number).
_FLAGS = {
    "OrderEnforcing": ("_has_reset",),
    "PassiveEnvChecker": ("checked_reset", "checked_step", "checked_data_reuse"),
    "RescaleAction": (),
    "TimeLimit": (),
}
# mjData's derived arrays that a task's step may read before it simulates (computed by the previous step's
# forward pass, not from the state alone): restored as they were, so its first reward after a resume is exact
_DERIVED = ("xpos", "xquat", "xmat", "xipos", "ximat", "subtree_com", "cvel", "cinert", "cfrc_ext", "cfrc_int")


def _chain(env: gym.Env) -> list[gym.Env]:
    """``env`` and each environment it wraps, outermost first."""
    out = [env]
    while isinstance(out[-1], gym.Wrapper):
        out.append(out[-1].env)
    return out


def unsavable(env: gym.Env) -> str | None:
    """Why ``env``'s state cannot be saved, or None where it can."""
    from gymnasium.envs.mujoco.mujoco_env import MujocoEnv

    for layer in _chain(env)[:-1]:
        if type(layer).__name__ not in _FLAGS:
            return f"its wrapper {type(layer).__name__} holds state dpsac cannot read"
    if not isinstance(env.unwrapped, MujocoEnv):
        return f"{type(env.unwrapped).__name__} is not a Gymnasium MuJoCo task, whose simulator state dpsac can save"
    return None


def get_state(env: gym.Env) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The state of a savable ``env`` (see ``unsavable``) as arrays and plain JSON data."""
    import mujoco

    task: Any = env.unwrapped
    model, data = task.model, task.data
    sim = np.empty(mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION), np.float64)
    mujoco.mj_getState(model, data, sim, mujoco.mjtState.mjSTATE_INTEGRATION)
    arrays = {"sim": sim, **{f"data.{k}": np.array(getattr(data, k)) for k in _DERIVED}}
    meta: dict[str, Any] = {
        "task": type(task).__name__,
        "np_random": task.np_random.bit_generator.state,
        "wrappers": {},
    }
    for layer in _chain(env)[:-1]:
        name = type(layer).__name__
        fields = {f: getattr(layer, f) for f in _FLAGS[name] if hasattr(layer, f)}  # as this Gymnasium has them
        if name == "TimeLimit":
            fields["_elapsed_steps"] = layer._elapsed_steps  # type: ignore[attr-defined]
        meta["wrappers"][name] = fields
    return arrays, meta


def set_state(env: gym.Env, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Put ``env`` (a fresh instance of the same task) in the state ``get_state`` read; ConfigError naming what
    does not fit where the state is another task's."""
    import mujoco

    task: Any = env.unwrapped
    model, data = task.model, task.data
    size = mujoco.mj_stateSize(model, mujoco.mjtState.mjSTATE_INTEGRATION)
    sim = arrays.get("sim")
    if meta.get("task") != type(task).__name__ or sim is None or sim.shape != (size,):
        raise ConfigError(
            f"the saved task state is {meta.get('task')!r}'s ({None if sim is None else sim.size} numbers), "
            f"not {type(task).__name__}'s ({size})"
        )
    wrappers = {type(layer).__name__: layer for layer in _chain(env)[:-1]}
    if set(meta.get("wrappers", {})) != set(wrappers):
        raise ConfigError(f"the saved task state has wrappers {sorted(meta['wrappers'])}, this task {sorted(wrappers)}")
    mujoco.mj_setState(model, data, np.asarray(sim, np.float64), mujoco.mjtState.mjSTATE_INTEGRATION)
    mujoco.mj_forward(model, data)  # every other derived quantity, from the state
    for k in _DERIVED:
        target = getattr(data, k)
        saved = arrays[f"data.{k}"]
        if saved.shape != target.shape:
            raise ConfigError(f"the saved task state's {k} has shape {saved.shape}, this task's {target.shape}")
        target[...] = saved
    task.np_random.bit_generator.state = meta["np_random"]
    for name, fields in meta["wrappers"].items():
        for field, value in fields.items():
            setattr(wrappers[name], field, value)
