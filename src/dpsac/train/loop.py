"""The Trainer: Algorithm 1's loop of act, step, store, update, evaluate and checkpoint, for one seed or a
population of seeds in lockstep."""

from __future__ import annotations

import logging
import sys
import time
from collections.abc import Callable, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from dpsac import runs
from dpsac.buffer import batch_spec, make_buffers
from dpsac.config import Config
from dpsac.envs import EnvFactory, EnvSource
from dpsac.evaluate import EVAL_COLUMNS
from dpsac.policy import save_agent_policy
from dpsac.runs import DivergenceError, Interrupted
from dpsac.runs.files import WriteError
from dpsac.runs.progress import WindowSummary, speed
from dpsac.runs.window import empty_window, window_means
from dpsac.train import resume_state
from dpsac.train.evaluation import bias_columns, evaluate
from dpsac.train.lanes import Lane, stack
from dpsac.train.step import Step

log = logging.getLogger("dpsac")

# Called with each evaluation's row; returning False stops the run (as Stable-Baselines3's callbacks do).
EvalCallback = Callable[[dict[str, Any]], "bool | None"]


class Trainer:
    """Trains a population of seeds (one seed is a single run) in lockstep; ``run()`` goes to ``total_steps``.

    The seeds' networks are stacked along a leading axis and updated by one vmapped update; each seed has
    its own task, buffer and random streams, and writes its own run directory exactly as a run alone would,
    through its ``runs.Recorder``. Built by ``train_population()``.
    """

    def __init__(
        self,
        cfgs: Sequence[Config],
        run_dirs: Sequence[Path],
        resume: bool,
        progress: bool,
        env: gym.Env | EnvFactory | None = None,
        callbacks: Sequence[EvalCallback] = (),
    ) -> None:
        import jax
        import jax.numpy as jnp

        from dpsac.agents import make_agent

        self.cfg, self.progress, self.callbacks = cfgs[0], progress, list(callbacks)
        cfg = self.cfg
        source: EnvSource = cfg.env if env is None else env
        self.lanes = [Lane(c, d, source) for c, d in zip(cfgs, run_dirs, strict=True)]
        self.spaces = spaces = self.lanes[0].spaces
        self.stopped = False  # a callback asked to stop
        self.signal: int | None = None  # a SIGTERM or SIGINT to honour at the end of the current step
        self.agent = agent = make_agent(cfg, self.spaces)
        keys = [jax.random.split(jax.random.PRNGKey(c.seed)) for c in cfgs]  # (init, acting) per seed
        self.state = jax.vmap(agent.init)(jnp.stack([k[0] for k in keys]))
        self.act_key = jnp.stack([k[1] for k in keys])
        self.clock = runs.Clock()
        self.update_start = max(cfg.exploration_steps or 0, cfg.batch_size)
        self.buffers = make_buffers(cfg, [c.seed for c in cfgs], spaces.obs_dim, spaces.act_dim)  # each seed's D
        spec = batch_spec(cfg.batch_size, spaces.obs_dim, spaces.act_dim)
        self.step = Step(agent, cfg, len(self.lanes), self.buffers.gather)
        batch = {k: jax.ShapeDtypeStruct(*v) for k, v in spec.items()}
        metric_shapes = jax.eval_shape(agent.update, self.step.lane_of(self.state, 0), batch)[1]
        self.metric_shapes = {k: v.shape for k, v in metric_shapes.items()}
        self.window = empty_window(self.metric_shapes, len(self.lanes))

        self.carry: resume_state.Carry | None = None  # the loop's, where a resume restores it
        if resume and (
            restored := resume_state.restore(self.lanes, self.state, self.buffers, self.step.lane_of, self.window)
        ):
            self.state, self.act_key, self.clock, self.carry = (
                restored.state,
                restored.act_key,
                restored.clock,
                restored.carry,
            )
        population = [lane.cfg.seed for lane in self.lanes] if len(self.lanes) > 1 else None
        eval_columns = self._eval_columns()
        for n, lane in enumerate(self.lanes):
            try:
                lane.record = runs.Recorder(
                    lane.cfg,
                    lane.run_dir,
                    eval_columns,
                    self.metric_shapes,
                    sparse=agent.sparse_metrics,
                    first_update=self.update_start,  # the step that ends the warm-up updates too
                    population=population,
                    purge_step=self.clock.step if resume else None,
                    clock=self.clock,
                    last_eval=lane.last_eval,
                )
            except WriteError as e:
                for opened in self.lanes[:n]:
                    opened.record.close()
                raise self._stopped(e) from e

    def _eval_columns(self) -> list[str]:
        from dpsac import bias

        return EVAL_COLUMNS + (bias.columns(self.agent.k) if self.cfg.bias_episodes else [])

    def _live(self) -> list[tuple[int, Lane]]:
        """The seeds still training (not diverged), with their index in the stacked state."""
        return [(i, lane) for i, lane in enumerate(self.lanes) if not lane.diverged]

    # --- the loop, in the order of Algorithm 1

    def run(self) -> None:
        cfg, clock = self.cfg, self.clock
        for lane in self.lanes:
            lane.record.status("running", clock, lane.last_eval)
            if not lane.resumed_episode:  # a resume that put the task back goes on with its episode
                lane.reset()
        bar = _progress_bar(cfg.total_steps, clock.step, self.progress)
        window_time, window_step, updates = clock.train_time, clock.step, 0  # the logging window so far
        sampled = None  # the actions the last update's call sampled from the updated policy, for the next step
        if self.carry is not None:  # as the checkpoint left them, so that the next rows are the same
            sampled, self.window, updates = self.carry.sampled, self.carry.window, self.carry.updates
            window_step, window_time = self.carry.window_step, self.carry.window_time
        try:
            live = self._live()
            while clock.step < cfg.total_steps and live:
                t0 = time.perf_counter()
                acts = self._act(sampled)  # act: uniform in the warm-up, else the policy's
                for i, lane in self._live():
                    lane.send(acts[i])  # step every seed's task (in parallel, with env_processes)...
                # ...observe, and reset where the episode ended; store each seed's transition in its D
                self.buffers.add({i: lane.receive() for i, lane in self._live()})
                clock.step += 1
                learning = clock.step >= self.update_start
                if learning and clock.compile_s is None:  # the first update compiles: timed apart
                    t = time.perf_counter()
                    sampled = self._update(learning)
                    clock.compile_s = _block(self.state, t)
                    log.info("compiled the update in %.1f s (reported apart from the speed)", clock.compile_s)
                    t0 = time.perf_counter()
                else:
                    sampled = self._update(learning)  # update, and sample the next step's actions
                clock.train_time += time.perf_counter() - t0
                bar.update(1)

                updates += cfg.updates_per_step if sampled is not None else 0
                if clock.step % cfg.log_every == 0 or clock.step == cfg.total_steps:
                    # speed over training time alone: evaluations, checkpoints and the compile are not in it
                    sps = speed(clock.step - window_step, clock.train_time - window_time)
                    self._log_progress(sps, updates)
                    bar.set_postfix_str(self._postfix(sps), refresh=False)
                    window_time, window_step, updates = clock.train_time, clock.step, 0
                if clock.step % cfg.eval_every == 0 or clock.step == cfg.total_steps:
                    self._evaluate()
                    bar.set_postfix_str(self._postfix(None), refresh=False)
                halting = self.stopped or self.signal is not None  # a callback or a signal: checkpoint, then stop
                if clock.step % cfg.checkpoint_every == 0 or clock.step == cfg.total_steps or halting:
                    carry = resume_state.Carry(sampled, self.window, updates, window_step, window_time)
                    resume_state.save(
                        self._live(), self.state, self.act_key, self.buffers, clock, self.step.lane_of, carry
                    )
                if self.stopped:
                    log.info("stopped at step %d: a callback asked to", clock.step)
                    break
                if self.signal is not None:
                    raise Interrupted(self.signal, clock.step)
                live = self._live()
            self._finish()
        except (KeyboardInterrupt, Interrupted):
            for _, lane in self._live():
                lane.record.status("interrupted", clock, lane.last_eval)
            raise
        except DivergenceError:
            raise
        except BaseException as e:
            for _, lane in self._live():
                lane.record.status("failed", clock, lane.last_eval, error=f"{type(e).__name__}: {e}")
            if isinstance(e, WriteError):
                raise self._stopped(e) from e
            raise
        finally:
            bar.close()
            for lane in self.lanes:
                lane.record.close()
                lane.close()

    def _finish(self) -> None:
        """The final policies and statuses; a seed that diverged ends the run with DivergenceError."""
        policies = self.agent.policy_params(self.state)
        for i, lane in self._live():
            lane.record.flush()  # before "done": a write that fails ends the run as failed, not done
            params = self.step.lane_of(policies, i)
            lane.record.policy(
                partial(save_agent_policy, cfg=lane.cfg, spaces=self.spaces, params=params, step=self.clock.step)
            )
            lane.record.status("stopped" if self.stopped else "done", self.clock, lane.last_eval)
        diverged = [lane for lane in self.lanes if lane.diverged]
        if diverged:
            raise DivergenceError("; ".join(lane.divergence for lane in diverged))

    def _stopped(self, e: WriteError) -> WriteError:
        """``e``, saying where the run stopped and how to go on once there is room."""
        held = runs.checkpoint_steps(self.lanes[0].run_dir)
        kept = f"its checkpoint at step {held[0]} intact" if held else "before its first checkpoint"
        return WriteError(
            f"{e}; the run stopped at step {self.clock.step}, {kept}: free some space and continue it with --resume"
        )

    def _act(self, sampled: Any) -> np.ndarray:
        """This step's actions [S, A]: uniform in the warm-up, then the policy's; a seed whose action is
        non-finite stops here (NaN parameters show first in the actions: the task never steps with them)."""
        if self.clock.step < self.cfg.exploration_steps:  # type: ignore[operator]
            return stack([lane.warmup_action() for lane in self.lanes])
        if sampled is None:  # no update before this step (learning has not started)
            obs = stack([lane.obs for lane in self.lanes])
            sampled, self.act_key = self.step.explore(self.agent.policy_params(self.state), obs, self.act_key)
        acts = np.asarray(sampled)
        live = self._live()
        if not np.all(np.isfinite(acts[[i for i, _ in live]])):
            means = window_means(self.window, len(self.lanes))
            for i, lane in live:
                if not np.all(np.isfinite(acts[i])):
                    bad = ["action", *lane.record.non_finite(means[i])]
                    self._diverge(lane, lane.record.diverged(self.clock, bad, means[i], lane.last_eval))
        return acts

    def _update(self, learning: bool) -> Any:
        """Once learning, the update on each seed's minibatch from its D and the next actions sampled from the
        updated policy; None before learning."""
        if not learning:
            return None
        obs = stack([lane.obs for lane in self.lanes])
        drawn = self.buffers.draw(self.cfg.updates_per_step, self.cfg.batch_size)
        self.state, self.window, sampled, self.act_key = self.step.update_and_act(
            self.state, drawn, self.window, obs, self.act_key
        )
        return sampled

    # --- what each event writes, through the lanes' recorders

    def _log_progress(self, sps: float | None, updates: int) -> None:
        means = window_means(self.window, len(self.lanes)) if updates else [{} for _ in self.lanes]
        self.window = empty_window(self.metric_shapes, len(self.lanes))
        for i, lane in self._live():
            window = WindowSummary(sps, updates, lane.episode, lane.window_returns, lane.window_lengths, means[i])
            diverged = lane.record.progress(self.clock, window, lane.last_eval)
            lane.window_returns, lane.window_lengths = [], []
            if diverged is not None:
                self._diverge(lane, diverged)

    def _diverge(self, lane: Lane, divergence: str) -> None:
        """Stop a seed whose figures became non-finite (its recorder has said so, ``divergence``): the other seeds
        of a population go on, and the run ends with DivergenceError once they are done."""
        lane.diverged, lane.divergence = True, divergence
        if len(self.lanes) > 1:  # the others go on; a run alone says it once, in the DivergenceError
            log.error("seed %d: %s", lane.cfg.seed, lane.divergence)

    def _evaluate(self) -> None:
        rows = []
        policies = self.agent.policy_params(self.state)
        for i, lane in self._live():
            t = time.perf_counter()
            policy = self.step.lane_of(policies, i)
            row, returns = evaluate(self.step, policy, lane, self.cfg, self.clock.step, self.clock.train_time)
            if self.cfg.bias_episodes:
                state = self.step.lane_of(self.state, i)
                row.update(bias_columns(self.step, self.agent, state, lane, self.cfg, self.clock.step))
            lane.last_eval = row["return_mean"]
            lane.record.evaluation(row, float(np.std(returns)))
            log.info(
                "%sstep %d: eval return %.1f +- %.1f over %d episodes (%.1f s)",
                f"seed {lane.cfg.seed}: " if len(self.lanes) > 1 else "",
                self.clock.step,
                lane.last_eval,
                float(np.std(returns)),
                len(returns),
                time.perf_counter() - t,
            )
            lane.record.status("running", self.clock, lane.last_eval)
            rows.append((lane, row))
        # after every seed's evaluation, so that a stop leaves the whole population at this step
        for lane, row in rows:
            for callback in self.callbacks:
                if callback({**row, "run_dir": lane.run_dir}) is False:
                    self.stopped = True

    def _postfix(self, sps: float | None) -> str:
        # progress.csv's sps: environment steps per second of training time (evaluations and checkpoints left out)
        parts = [] if sps is None else [f"{sps:.0f} steps/s training"]
        evals = [lane.last_eval for _, lane in self._live() if lane.last_eval is not None]
        if evals:
            parts.append(f"eval {np.mean(evals):.1f}" + (f" (mean of {len(evals)} seeds)" if len(evals) > 1 else ""))
        return ", ".join(parts)


def _block(tree: Any, since: float) -> float:
    """Seconds from ``since`` until ``tree``'s arrays are computed."""
    import jax

    jax.block_until_ready(tree)
    return time.perf_counter() - since


def _progress_bar(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm

    # disable=None turns the bar off where stderr is not a terminal (CI logs, sweeps); the postfix gives
    # progress.csv's sps, not tqdm's wall-clock rate
    return tqdm(
        total=total,
        initial=initial,
        unit="step",
        dynamic_ncols=True,
        smoothing=0.05,
        disable=None if enabled else True,
        file=sys.stderr,
        bar_format="{l_bar}{bar}| {n_fmt}/{total_fmt} [{elapsed}<{remaining}{postfix}]",
    )
