"""A seed's training task in a process of its own (``env_processes``), so that a population's tasks step in
parallel."""

from __future__ import annotations

import contextlib
from typing import Any, SupportsFloat, cast

import gymnasium as gym
import numpy as np

from dpsac import env_state
from dpsac.config import ConfigError
from dpsac.envs import EnvFactory, EnvSource, make_env
from dpsac.runs.signals import ignore_stop_signals


class TaskProcess:
    """The same task as in the trainer's process (made by ``make_env`` from the same source and seed, reset with
    the same seeds), so the seed's episodes are exactly as when it steps in the trainer's thread. Spawned, not
    forked: the trainer's process runs XLA's threads."""

    def __init__(self, source: EnvSource, seed: int) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=task_worker, args=(child, source, seed), daemon=True)
        self.proc.start()
        child.close()
        self._answer()  # made, or the error that prevented it

    def _answer(self) -> Any:
        try:
            kind, value = self.conn.recv()
        except EOFError:
            raise RuntimeError(f"the task's process died (exit code {self.proc.exitcode})") from None
        if kind == "error":
            raise RuntimeError(f"the task's process failed: {value}")
        return value

    def unsavable(self) -> str | None:
        """Why the task's state cannot be saved (``env_state.unsavable``), or None."""
        self.conn.send(("unsavable", None))
        return cast(str | None, self._answer())

    def get_state(self) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        self.conn.send(("get_state", None))
        return cast(tuple[dict[str, np.ndarray], dict[str, Any]], self._answer())

    def set_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        self.conn.send(("set_state", (arrays, meta)))
        self._answer()

    def reset(self, seed: int) -> tuple[np.ndarray, dict[str, Any]]:
        self.conn.send(("reset", seed))
        return self._answer(), {}

    def send(self, act: np.ndarray) -> None:
        self.conn.send(("step", act))

    def receive(self) -> tuple[Any, SupportsFloat, bool, bool]:
        return cast(tuple[Any, SupportsFloat, bool, bool], self._answer())

    def close(self) -> None:
        if self.proc.is_alive():
            with contextlib.suppress(OSError):
                self.conn.send(("close", None))
            self.proc.join(5)
        if self.proc.is_alive():
            self.proc.kill()
        self.conn.close()


def task_worker(conn: Any, source: EnvSource, seed: int) -> None:
    """The loop of a ``TaskProcess``: make the task, then reset and step it as asked until told to close.

    The trainer alone answers the stop signals (it finishes its step, checkpoints and closes this process); a
    trainer that dies closes the pipe, which ends this loop.
    """
    ignore_stop_signals()
    try:
        env, _ = make_env(source, seed)
        conn.send(("ok", None))
        while True:
            cmd, arg = conn.recv()
            if cmd == "step":
                next_obs, rew, terminated, truncated, _ = env.step(arg)
                conn.send(("ok", (np.asarray(next_obs), float(rew), bool(terminated), bool(truncated))))
            elif cmd == "reset":
                conn.send(("ok", np.asarray(env.reset(seed=arg)[0])))
            elif cmd == "unsavable":
                conn.send(("ok", env_state.unsavable(env)))
            elif cmd == "get_state":
                conn.send(("ok", env_state.get_state(env)))
            elif cmd == "set_state":
                try:
                    env_state.set_state(env, *arg)
                except ConfigError as e:  # a state that does not fit: the trainer says so, in its own words
                    conn.send(("error", str(e)))
                    continue
                conn.send(("ok", None))
            else:
                env.close()
                return
    except EOFError:  # the trainer is gone
        return
    except Exception as e:
        with contextlib.suppress(OSError):
            conn.send(("error", f"{type(e).__name__}: {e}"))


def check_sendable(env: gym.Env | EnvFactory) -> None:
    """With env_processes each task is made in a process of its own, from a source that must get there."""
    from multiprocessing.reduction import ForkingPickler

    if isinstance(env, gym.Env):
        raise ConfigError(
            f"env={env!r} is invalid with env_processes: an instance cannot move to another process; "
            "pass a Gymnasium id or a factory"
        )
    try:
        ForkingPickler.dumps(env)  # as a spawned process is sent its arguments
    except Exception as e:  # whatever stops it (PicklingError, AttributeError, TypeError...): it cannot be sent
        raise ConfigError(
            f"env={env!r} is invalid with env_processes: a task's process cannot receive it ({e}); pass a "
            "Gymnasium id or a factory defined at a module's top level (not a lambda or a nested function)"
        ) from None
