"""Stable-Baselines3's SAC and TD3 at dpsac's settings, written as dpsac run directories (``impl = "sb3"``).

The parity check of dpsac's agents: the same configuration trains SB3's implementation, and its runs are
evaluated by dpsac's own protocol (the same evaluation seeds, episodes and steps) into the same files, through
the same ``runs.Recorder`` as dpsac's trainer (``config.json``, ``status.json``, ``eval.csv``, ``progress.csv``
with what SB3's logger holds in dpsac's names, TensorBoard events, and the final ``policy.safetensors``), so
that ``dpsac report`` draws them beside ours and ``dpsac eval`` runs their policies. ``SB3Run`` puts dpsac's
schedule (evaluations, progress rows, checkpoints, stops) around SB3's own loop.
``dpsac.peers.sb3_model`` is the one place where dpsac's settings are mapped to SB3's; what cannot be mapped is
refused there (``check_sb3``), before anything is written. Needs the ``[bench]`` extra.

An SB3 run checkpoints as a dpsac run does (``checkpoint_every``, and at SIGTERM, SIGUSR2 or a first Ctrl-C), in
the same two-generation, checksummed format: every state dict SB3 saves itself (networks, targets, optimisers)
and its temperature, the filled part of its replay buffer, its counters and its random generators (torch's,
numpy's, Python's, the action space's). ``--resume`` continues it from there, in a new episode (as a dpsac
run: the simulator's state is not saved).
"""

from __future__ import annotations

import logging
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from dpsac import runs
from dpsac.config import Config, ConfigError
from dpsac.envs import make_env
from dpsac.evaluate import EVAL_COLUMNS, eval_row, run_episodes
from dpsac.peers.sb3_model import checkpoint_arrays, policy_layers, restore, sb3_class, sb3_model
from dpsac.policy import save_agent_policy
from dpsac.runs import DivergenceError, Interrupted, deferred_signals, episode_seed, eval_seed
from dpsac.runs.progress import WindowSummary, speed
from dpsac.runs.window import Window, add_means_to_window, window_means

log = logging.getLogger("dpsac")

# why a resume of an SB3 run starts a fresh episode, whatever its task
UNSAVABLE = "a Stable-Baselines3 run checkpoints its model and buffer, not its task"


def train_metrics(model: Any, values: dict[str, Any], updates: range) -> dict[str, float]:
    """What one ``train()`` call of SB3 logged (``values``: its logger's ``name_to_value``), in dpsac's names and
    units; ``updates``: the gradient steps that call took (SB3's ``_n_updates`` before, after).

    SB3 halves the sum of its critics' squared errors; dpsac's ``critic_loss`` is the sum. SB3 logs no entropy: its
    temperature loss is -log(alpha) (logp + target) with alpha the temperature of the step, so the mean logp comes
    back from it (exactly at one gradient step per call, as dpsac's settings give; a mean over the call's steps
    otherwise). TD3's actor loss counts only where the call updated the actor (every ``policy_delay``-th update;
    SB3's logger keeps the previous one otherwise)."""
    out = {"critic_loss": 2.0 * float(values["train/critic_loss"])}
    if hasattr(model, "policy_delay"):
        if any(u % model.policy_delay == 0 for u in updates):
            out["policy_loss"] = float(values["train/actor_loss"])
        return out
    alpha = float(values["train/ent_coef"])
    out.update(alpha=alpha, policy_loss=float(values["train/actor_loss"]))
    if "train/ent_coef_loss" in values and alpha != 1.0:  # autotuned: log(alpha) != 0 to divide by
        out["alpha_loss"] = float(values["train/ent_coef_loss"])
        out["entropy"] = out["alpha_loss"] / np.log(alpha) + float(model.target_entropy)
    return out


class SB3Run:
    """One SB3 run into its run directory, on dpsac's schedule around SB3's own loop (``model.learn``).

    SB3's callback (``_schedule``) calls ``at_step`` after each environment step, before the transition is stored
    and SB3's update of that step (the episodes that ended, the evaluation), and ``between_steps`` before the next
    step, after that update (its metrics into the window, the progress row, the checkpoint, a stop). Everything
    it writes goes through the ``runs.Recorder``, as dpsac's own runs write.
    """

    window: Window  # the updates' metrics since the last progress row
    updates: int  # the gradient steps they took
    returns: list[float]  # the training episodes that ended since, and their lengths
    lengths: list[int]
    window_step: int  # the step and training time of the last row (or of the start)
    window_time: float

    def __init__(self, cfg: Config, run_dir: Path, resume: bool) -> None:
        import torch

        if cfg.threads is not None:
            torch.set_num_threads(cfg.threads)
        self.cfg, self.run_dir = cfg, run_dir
        self.env, self.spaces = make_env(cfg.env, cfg.seed)
        self.eval_env, _ = make_env(cfg.env)
        self.model = sb3_model(cfg, self.env)
        self.start, self.train_time, self.last_eval = self._resume() if resume else (0, 0.0, None)
        self.signal: int | None = None  # a stop signal to honour before the next step (``deferred_signals``)
        self.halted_at: int | None = None  # the step a signal stopped the run at
        self.divergence: str | None = None  # why the run stopped on non-finite figures, for the DivergenceError
        runs.truncate_logs(run_dir, self.start)
        sb3 = sb3_class(cfg)[1]
        self.record = runs.Recorder(
            cfg,
            run_dir,
            EVAL_COLUMNS,
            dict.fromkeys(sb3.metrics, ()),  # what SB3's logger holds, in dpsac's names: progress.csv's columns
            sparse=sb3.sparse,
            first_update=(cfg.exploration_steps or 0) + 1,  # SB3 updates after every step past its learning_starts
            population=None,  # SB3 trains one seed at a time, even with --seeds
            purge_step=self.start if resume else None,
        )
        self.n_updates = int(self.model._n_updates)  # SB3's count of gradient steps, as of the window
        self.t_start, self.spent_evaluating = time.perf_counter(), 0.0
        self._open_window(self.start, self.train_time)

    def _resume(self) -> tuple[int, float, float | None]:
        """The checkpoint's step, training time and last evaluation, its state restored into the model; none:
        step 0."""
        if runs.find_checkpoint(self.run_dir) is None:
            log.warning("%s has no checkpoint to continue: starting it again from step 0", self.run_dir)
            return 0, 0.0, None
        arrays, meta = runs.load_checkpoint(self.run_dir)
        start = int(meta["step"])
        try:
            restore(self.model, arrays, meta, start)
        except (KeyError, ValueError, TypeError, RuntimeError) as e:
            raise ConfigError(f"the checkpoint in {str(self.run_dir)!r} does not fit this configuration: {e}") from e
        # the interrupted episode cannot be restored: the next one starts from a seed of its own
        self.model.env.seed(episode_seed(self.cfg.seed, start))
        log.info("resumed %s at step %d (sb3)", self.run_dir, start)
        return start, float(meta["train_time"]), meta["last_eval"]

    @property
    def step(self) -> int:
        return int(self.model.num_timesteps)

    def clock(self, step: int) -> runs.Clock:
        """``step``, and the training time up to now: the checkpoint's, plus this process's less its evaluations."""
        return runs.Clock(step, self.train_time + time.perf_counter() - self.t_start - self.spent_evaluating)

    def run(self) -> None:
        """Train to ``total_steps``: SB3's loop, then the final checkpoint (a later --resume with more
        ``total_steps`` goes on from it) and policy (which load_policy, dpsac eval and dpsac export read)."""
        self.record.status("running", self.clock(self.start), self.last_eval)
        try:
            with deferred_signals(self):
                self.model.learn(
                    total_timesteps=self.cfg.total_steps - self.start,
                    callback=_schedule(self),
                    reset_num_timesteps=self.start == 0,
                    progress_bar=False,
                )
            if self.halted_at is None and self.divergence is None:
                self._log_progress(self.step)  # the last update's row: no step follows it
            if self.divergence is not None:
                raise DivergenceError(self.divergence)
            if self.halted_at is not None:
                assert self.signal is not None
                raise Interrupted(self.signal, self.halted_at)
            step = self.step
            self._checkpoint(step)
            layers = policy_layers(self.model)
            self.record.policy(partial(save_agent_policy, cfg=self.cfg, spaces=self.spaces, params=layers, step=step))
            self.record.status("done", self.clock(step), self.last_eval)
        except DivergenceError:
            raise  # status.json already says "diverged", at the step it did
        except BaseException as e:
            interrupted = isinstance(e, KeyboardInterrupt | Interrupted)
            # SB3 often fails on the NaN parameters (a Normal of NaN) before the next progress row shows them
            if not interrupted:
                self._take_update()
                metrics = window_means(self.window, 1)[0]
                if bad := self.record.non_finite(metrics):
                    self.divergence = self.record.diverged(self.clock(self.step), bad, metrics, self.last_eval)
                    raise DivergenceError(f"{self.divergence}; SB3 then failed: {e}") from e
            state = "interrupted" if interrupted else "failed"
            step = self.halted_at if self.halted_at is not None else self.step
            self.record.status(state, self.clock(step), self.last_eval, error=str(e))
            raise
        finally:
            self.record.close()
            self.env.close()
            self.eval_env.close()

    # --- dpsac's schedule, called by SB3's loop through ``_schedule``

    def at_step(self, step: int, infos: list[dict[str, Any]]) -> bool:
        """SB3 took ``step``: the episodes it ended, and the evaluation when due; False stops SB3's loop before
        it stores the step (a halt: the checkpoint holds the step before it)."""
        if self.halted_at is not None or self.divergence is not None:
            return False
        for info in infos:  # SB3's Monitor adds the episode's return and length at its end
            if "episode" in info:
                self.returns.append(float(info["episode"]["r"]))
                self.lengths.append(int(info["episode"]["l"]))
        if step % self.cfg.eval_every == 0 or step == self.cfg.total_steps:
            self._evaluate(step)
        return True

    def between_steps(self, step: int) -> None:
        """SB3 is to take the step after ``step``, its update of ``step`` done: the progress row, the checkpoint,
        and a stop that a signal asked for."""
        self._log_progress(step)
        if self.divergence is not None:
            return  # the last good checkpoint stays; at_step stops SB3's loop
        halting = self.signal is not None
        if step != self.start and (step % self.cfg.checkpoint_every == 0 or halting):
            self._checkpoint(step)
        if halting:
            self.halted_at = step

    # --- what each event writes, through the recorder

    def _open_window(self, step: int, train_time: float) -> None:
        """progress.csv's next row from here: the updates' metrics and the episodes that end from ``step`` on."""
        self.window, self.updates, self.returns, self.lengths = {}, 0, [], []
        self.window_step, self.window_time = step, train_time

    def _take_update(self) -> None:
        """SB3's last ``train()`` call, if it updated since: its gradient steps and logged metrics into the window."""
        now = int(self.model._n_updates)
        if now > self.n_updates:
            metrics = train_metrics(self.model, self.model.logger.name_to_value, range(self.n_updates + 1, now + 1))
            add_means_to_window(self.window, metrics, now - self.n_updates)
            self.updates += now - self.n_updates
            self.n_updates = now

    def _log_progress(self, step: int) -> None:
        """The last update into the window, and every ``log_every`` steps (and at the end) the window as a
        progress.csv row."""
        self._take_update()
        if step == self.start or (step % self.cfg.log_every != 0 and step != self.cfg.total_steps):
            return
        clock = self.clock(step)
        window = WindowSummary(
            sps=speed(step - self.window_step, clock.train_time - self.window_time),
            updates=self.updates,
            episodes=self.model._episode_num,
            returns=self.returns,
            lengths=self.lengths,
            metrics=window_means(self.window, 1)[0],
        )
        self.divergence = self.record.progress(clock, window, self.last_eval)
        if self.divergence is None:  # as dpsac's runs: a diverged run writes no row, and stops
            self._open_window(step, clock.train_time)

    def _evaluate(self, step: int) -> None:
        """dpsac's evaluation of SB3's deterministic policy: eval.csv's row, and status.json."""
        t = time.perf_counter()
        returns, lengths = run_episodes(self._act, self.eval_env, self.cfg.eval_episodes, eval_seed(self.cfg.seed))
        self.spent_evaluating += time.perf_counter() - t
        self.last_eval = float(np.mean(returns))
        clock = self.clock(step)
        self.record.evaluation(eval_row(step, returns, lengths, clock.train_time), float(np.std(returns)))
        log.info("step %d: eval return %.1f +- %.1f (sb3)", step, self.last_eval, float(np.std(returns)))
        self.record.status("running", clock, self.last_eval)

    def _act(self, obs: np.ndarray) -> np.ndarray:
        return np.asarray(self.model.predict(obs, deterministic=True)[0])

    def _checkpoint(self, step: int) -> None:
        arrays, meta = checkpoint_arrays(self.model)
        self.record.checkpoint(self.clock(step), arrays, {"last_eval": self.last_eval, **meta})


def _schedule(run: SB3Run) -> Any:
    """The SB3 callback that calls ``run``'s schedule: SB3's loop calls ``_on_step`` after each environment step
    and ``_on_rollout_start`` before the next (one step per rollout, at ``train_freq=1``). Defined here, as a run
    starts: it subclasses SB3's BaseCallback, and this module imports SB3 only then."""
    from stable_baselines3.common.callbacks import BaseCallback

    class Schedule(BaseCallback):
        def _on_rollout_start(self) -> None:
            run.between_steps(int(self.num_timesteps))

        def _on_step(self) -> bool:
            return run.at_step(int(self.num_timesteps), self.locals["infos"])

    return Schedule()


def train_sb3(cfg: Config, run_dir: Path, resume: bool = False) -> None:
    """Train SB3's agent for ``cfg`` into ``run_dir`` (its config.json already written): eval.csv by dpsac's
    protocol at every ``eval_every`` steps and at the end, progress.csv, TensorBoard events, status.json and the
    checkpoint as a dpsac run keeps them. ``resume``: continue from the run's checkpoint (none: start again)."""
    SB3Run(cfg, run_dir, resume).run()
