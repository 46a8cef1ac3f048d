"""The one interaction loop: warm-up, acting, storing, updating, evaluating, logging, checkpointing."""

from __future__ import annotations

import contextlib
import copy
import dataclasses
import logging
import math
import signal
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol, SupportsFloat, cast

import gymnasium as gym
import numpy as np

from dpsac import device as devices
from dpsac import runs
from dpsac.buffer import FIELDS
from dpsac.config import Config, ConfigError, resolve
from dpsac.envs import EnvFactory, EnvSource, check_spaces, make_env
from dpsac.evaluate import EVAL_COLUMNS, eval_row

if TYPE_CHECKING:
    from dpsac.agents import Agent

log = logging.getLogger("dpsac")

# Called with each evaluation's row; returning False stops the run (as Stable-Baselines3's callbacks do).
EvalCallback = Callable[[dict[str, Any]], "bool | None"]


class DivergenceError(RuntimeError):
    """A loss, Q-value or temperature became non-finite; the run stopped and wrote diagnostics."""


class Interrupted(RuntimeError):
    """SIGTERM or SIGINT arrived: the run checkpointed at the end of its current step and stopped."""

    def __init__(self, signum: int, step: int) -> None:
        self.signum = signum
        super().__init__(
            f"{signal.Signals(signum).name} at step {step}: checkpointed; continue with the same command and --resume"
        )


def episode_seed(seed: int, episode: int) -> int:
    """Each training episode's reset seed: a resumed run's fresh episode is as reproducible as any other."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


class _Lane:
    """One seed of the population: its task, buffer, random streams and episode, and the recorder of its run."""

    record: runs.Recorder

    def __init__(self, cfg: Config, run_dir: Path, source: EnvSource, on_device: bool) -> None:
        from dpsac.buffer import ReplayBuffer

        self.cfg, self.run_dir = cfg, run_dir
        self.task: gym.Env | _TaskProcess
        if cfg.env_processes:
            self.task = _TaskProcess(source, cfg.seed)  # the training task; evaluation stays in this process
            self.eval_env, self.spaces = make_env(source)
        else:
            self.task, self.spaces = make_env(source, cfg.seed)
            # an instance serves training; evaluation gets its own copy, so episodes do not interleave
            self.eval_env, _ = make_env(copy.deepcopy(self.task.unwrapped) if isinstance(source, gym.Env) else source)
        self.act = np.zeros(0, np.float32)  # the action sent, until its outcome is received
        # on_device: the contents go to the trainer's DeviceStore; this one keeps the slots and the generator
        self.buffer = ReplayBuffer(cfg.buffer_size, self.spaces.obs_dim, self.spaces.act_dim, cfg.seed, not on_device)
        self.slot = 0  # where the last transition went
        self.last: dict[str, Any] = {}  # the last transition, for the DeviceStore
        self.warmup_rng = np.random.Generator(np.random.PCG64([cfg.seed, 1]))  # uniform warm-up actions
        self.episode = 0  # training episodes started
        self.last_eval: float | None = None
        self.diverged = False  # stopped with divergence.json; the other seeds of a population go on
        self.divergence = ""  # why, for the DivergenceError the run ends with
        self.obs = np.zeros(0, np.float32)
        self.ep_return, self.ep_length = 0.0, 0
        self.window_returns: list[float] = []
        self.window_lengths: list[int] = []

    def reset(self) -> None:
        obs, _ = self.task.reset(seed=episode_seed(self.cfg.seed, self.episode))
        self.obs = np.asarray(obs)
        self.ep_return, self.ep_length = 0.0, 0

    def send(self, act: np.ndarray) -> None:
        """Start the step with ``act``: in the task's own process it runs while the other seeds' do."""
        self.act = act
        if isinstance(self.task, _TaskProcess):
            self.task.send(act)

    def receive(self) -> None:
        """Finish the step: store the transition, and start the next episode where this one ended."""
        act = self.act
        if isinstance(self.task, _TaskProcess):
            next_obs, rew, terminated, truncated = self.task.receive()
        else:
            next_obs, rew, terminated, truncated, _ = self.task.step(act)
        scaled = float(rew) * self.cfg.reward_scale
        self.slot = self.buffer.add(self.obs, act, scaled, next_obs, bool(terminated))
        if not self.buffer.stored:
            self.last = {"obs": self.obs, "act": act, "rew": scaled, "next_obs": next_obs, "terminated": terminated}
        self.ep_return += float(rew)
        self.ep_length += 1
        self.obs = np.asarray(next_obs)
        if terminated or truncated:
            self.window_returns.append(self.ep_return)
            self.window_lengths.append(self.ep_length)
            self.episode += 1
            self.reset()

    def close(self) -> None:
        self.task.close()
        self.eval_env.close()


class _TaskProcess:
    """A seed's training task in a process of its own, so that a population's tasks step in parallel.

    The same task as in the trainer's process (made by ``make_env`` from the same source and seed, reset with
    the same seeds), so the seed's episodes are exactly as when it steps in the trainer's thread. Spawned, not
    forked: the trainer's process runs XLA's threads.
    """

    def __init__(self, source: EnvSource, seed: int) -> None:
        import multiprocessing

        ctx = multiprocessing.get_context("spawn")
        self.conn, child = ctx.Pipe()
        self.proc = ctx.Process(target=_task_worker, args=(child, source, seed), daemon=True)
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


def _task_worker(conn: Any, source: EnvSource, seed: int) -> None:
    """The loop of a ``_TaskProcess``: make the task, then reset and step it as asked until told to close.

    Ctrl-C and SIGTERM reach the whole process group; the trainer alone answers them (it finishes its step,
    checkpoints and closes this process), so they are ignored here. A trainer that dies closes the pipe, which
    ends this loop.
    """
    for s in (signal.SIGINT, signal.SIGTERM, *([signal.SIGUSR2] if hasattr(signal, "SIGUSR2") else [])):
        signal.signal(s, signal.SIG_IGN)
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
            else:
                env.close()
                return
    except EOFError:  # the trainer is gone
        return
    except Exception as e:
        with contextlib.suppress(OSError):
            conn.send(("error", f"{type(e).__name__}: {e}"))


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
        self.on_device = on_device = buffer_on_device(cfg)
        self.lanes = [_Lane(c, d, source, on_device) for c, d in zip(cfgs, run_dirs, strict=True)]
        self.spaces = self.lanes[0].spaces
        self.stopped = False  # a callback asked to stop
        self.signal: int | None = None  # a SIGTERM or SIGINT to honour at the end of the current step
        self.agent = agent = make_agent(cfg, self.spaces)
        keys = [jax.random.split(jax.random.PRNGKey(c.seed)) for c in cfgs]  # (init, acting) per seed
        self.state = jax.vmap(agent.init)(jnp.stack([k[0] for k in keys]))
        self.act_key = jnp.stack([k[1] for k in keys])
        self.clock = runs.Clock()
        self.update_start = max(cfg.exploration_steps or 0, cfg.batch_size)

        def explore(policy: Any, obs: Any, key: Any) -> tuple[Any, Any]:
            key, sub = jax.random.split(key)
            return agent.explore(policy, obs[None], sub)[0], key

        # several updates per environment step run as one lax.scan over their minibatches: one call, not U
        learn = learn_fn(agent) if cfg.updates_per_step == 1 else scan_learn(learn_fn(agent))

        def learn_act(state: Any, batch: Any, acc: Any, obs: Any, key: Any) -> tuple[Any, Any, Any, Any]:
            # the update, then the next action from the updated policy (the order of Algorithm 1), in one call:
            # one dispatch and one transfer per environment step
            state, acc = learn(state, batch, acc)
            act, key = explore(agent.policy_params(state), obs, key)
            return state, acc, act, key

        lanes_learn_act = _over_lanes(learn_act, len(self.lanes))
        self._learn_act = jax.jit(lanes_learn_act, donate_argnums=(0, 2))
        if on_device:
            from dpsac.buffer import DeviceStore

            self.store: DeviceStore | None = DeviceStore(
                len(self.lanes), cfg.buffer_size, self.spaces.obs_dim, self.spaces.act_dim
            )

            def gather_learn_act(
                state: Any, store: Any, idx: Any, acc: Any, obs: Any, key: Any
            ) -> tuple[Any, Any, Any, Any]:
                # the minibatch gathered where the buffer lives, the update and the next action: only the indices
                # cross from the host. The step's transitions go in by a call of their own (``_insert``): traced
                # into this one, XLA copied the whole store every step (50 ms a step for a 1M-transition buffer)
                return lanes_learn_act(state, DeviceStore.gather(store, idx), acc, obs, key)

            self._gather_learn_act = jax.jit(gather_learn_act, donate_argnums=(0, 3))
            self._insert = jax.jit(DeviceStore.insert, donate_argnums=0)
        else:
            self.store = None
        self._explore = jax.jit(_over_lanes(explore, len(self.lanes)))
        self._greedy = jax.jit(lambda policy, obs: agent.greedy(policy, obs[None])[0])

        def probe(state: Any, obs: Any, key: Any) -> tuple[Any, Any]:
            key, sub = jax.random.split(key)
            p = agent.probe(state, obs[None], sub)
            return p._replace(
                **{f: getattr(p, f)[..., 0] for f in ("logp", "alpha", "q", "member", "member_logp")}, act=p.act[0]
            ), key

        self._probe = jax.jit(probe)
        self._lane_of = jax.jit(lambda tree, i: jax.tree.map(lambda x: x[i], tree))
        batch_spec = {k: jax.ShapeDtypeStruct(*v) for k, v in self.lanes[0].buffer.batch_spec(cfg.batch_size).items()}
        one = self._lane_of(self.state, 0)
        metric_shapes = jax.eval_shape(agent.update, one, batch_spec)[1]
        self.metric_shapes = {k: v.shape for k, v in metric_shapes.items()}
        self.acc = self._zero_acc()

        if resume:
            self._restore()
        population = [lane.cfg.seed for lane in self.lanes] if len(self.lanes) > 1 else None
        eval_columns, progress_columns = self._eval_columns(), self._progress_columns()
        for lane in self.lanes:
            lane.record = runs.Recorder(
                lane.cfg,
                lane.run_dir,
                eval_columns,
                progress_columns,
                update_start=self.update_start,
                population=population,
                purge_step=self.clock.step if resume else None,
            )

    def _eval_columns(self) -> list[str]:
        from dpsac import bias

        return EVAL_COLUMNS + (bias.columns(self.agent.k) if self.cfg.bias_episodes else [])

    def _progress_columns(self) -> list[str]:
        cols = ["step", "wall_time", "sps", "updates", "episodes", "train_return", "train_length"]
        for k, shape in self.metric_shapes.items():
            cols += [k] if shape == () else [f"{k}_{i + 1}" for i in range(shape[0])]
        return cols

    def _live(self) -> list[tuple[int, _Lane]]:
        """The seeds still training (not diverged), with their index in the stacked state."""
        return [(i, lane) for i, lane in enumerate(self.lanes) if not lane.diverged]

    # --- the loop, in the order of Algorithm 1

    def run(self) -> None:
        cfg, clock = self.cfg, self.clock
        for lane in self.lanes:
            lane.record.status("running", clock, lane.last_eval)
            lane.reset()
        bar = _progress_bar(cfg.total_steps, clock.step, self.progress)
        window_time, window_step, updates = clock.train_time, clock.step, 0  # the logging window so far
        next_act = None  # the next actions, computed with the update that preceded them
        try:
            live = self._live()
            while clock.step < cfg.total_steps and live:
                t0 = time.perf_counter()
                acts = self._actions(next_act)
                live = self._live()  # a seed whose action is non-finite stopped
                for i, lane in live:
                    lane.send(acts[i])  # act (in parallel, with env_processes)...
                for _, lane in live:
                    lane.receive()  # ...store, and reset where the episode ended
                clock.step += 1
                next_act = self._learn(t0)  # update and pick the next actions, once learning has started
                bar.update(1)

                updates += cfg.updates_per_step if next_act is not None else 0
                if clock.step % cfg.log_every == 0 or clock.step == cfg.total_steps:
                    # speed over training time alone: evaluations, checkpoints and the compile are not in it
                    sps = (clock.step - window_step) / max(clock.train_time - window_time, 1e-9)
                    self._log_progress(sps, updates)
                    bar.set_postfix_str(self._postfix(sps), refresh=False)
                    window_time, window_step, updates = clock.train_time, clock.step, 0
                if clock.step % cfg.eval_every == 0 or clock.step == cfg.total_steps:
                    self._evaluate()
                    bar.set_postfix_str(self._postfix(None), refresh=False)
                halting = self.stopped or self.signal is not None  # a callback or a signal: checkpoint, then stop
                if clock.step % cfg.checkpoint_every == 0 or clock.step == cfg.total_steps or halting:
                    self._checkpoint()
                if self.stopped:
                    log.info("stopped at step %d: a callback asked to", clock.step)
                    break
                if self.signal is not None:
                    raise Interrupted(self.signal, clock.step)
                live = self._live()
            for i, lane in self._live():
                lane.record.policy(self.spaces, self._lane_of(self.agent.policy_params(self.state), i), clock.step)
                lane.record.status("stopped" if self.stopped else "done", clock, lane.last_eval)
            diverged = [lane for lane in self.lanes if lane.diverged]
            if diverged:
                raise DivergenceError("; ".join(lane.divergence for lane in diverged))
        except (KeyboardInterrupt, Interrupted):
            for _, lane in self._live():
                lane.record.status("interrupted", clock, lane.last_eval)
            raise
        except DivergenceError:
            raise
        except BaseException as e:
            for _, lane in self._live():
                lane.record.status("failed", clock, lane.last_eval, error=f"{type(e).__name__}: {e}")
            raise
        finally:
            bar.close()
            for lane in self.lanes:
                lane.record.close()
                lane.close()

    def _actions(self, next_act: Any) -> np.ndarray:
        """This step's actions [S, A]: uniform in the warm-up, then the policy's (from the last update's call)."""
        if self.clock.step < self.cfg.exploration_steps:  # type: ignore[operator]
            return _stack(
                [lane.warmup_rng.uniform(-1.0, 1.0, self.spaces.act_dim).astype(np.float32) for lane in self.lanes]
            )
        if next_act is None:  # no update before this step (learning has not started)
            obs = _stack([lane.obs for lane in self.lanes])
            next_act, self.act_key = self._explore(self.agent.policy_params(self.state), obs, self.act_key)
        acts = np.asarray(next_act)
        # NaN parameters show here first: never step the task with them (a diverged seed's are NaN)
        live = self._live()
        if not np.all(np.isfinite(acts[[i for i, _ in live]])):
            means = self._metric_means()
            for i, lane in live:
                if not np.all(np.isfinite(acts[i])):
                    self._check_finite(lane, means[i], also=("action",))
        return acts

    def _learn(self, t0: float) -> Any:
        """After the step: store (on the device), update and act; returns the next actions (None: no update).

        Adds the step's time since ``t0`` to the training time; the first update's compile is timed apart.
        """
        import jax

        clock = self.clock
        learning = clock.step >= self.update_start
        if learning and clock.compile_s is None:
            t = time.perf_counter()
            next_act = self._update(learning)
            jax.block_until_ready(self.state)
            clock.compile_s = time.perf_counter() - t
            log.info("compiled the update in %.1f s (reported apart from the speed)", clock.compile_s)
            t0 = time.perf_counter()
        else:
            next_act = self._update(learning) if learning or self.store is not None else None
        clock.train_time += time.perf_counter() - t0
        return next_act

    def _update(self, learning: bool) -> Any:
        """The step's transitions into the DeviceStore (if any) and, once learning, the update and next actions."""
        obs = _stack([lane.obs for lane in self.lanes])
        if self.store is None:
            self.state, self.acc, next_act, self.act_key = self._learn_act(
                self.state, self._sample(), self.acc, obs, self.act_key
            )
            return next_act
        # a diverged seed no longer steps: its last transition is written again where it already is
        new = {f: _stack([np.asarray(lane.last[f], np.float32) for lane in self.lanes]) for f in FIELDS}
        slots = np.array([lane.slot for lane in self.lanes], np.int32)
        self.store.arrays = self._insert(self.store.arrays, new, slots)  # in place: the store is donated
        if not learning:
            return None
        self.state, self.acc, next_act, self.act_key = self._gather_learn_act(
            self.state, self.store.arrays, self._sample_indices(), self.acc, obs, self.act_key
        )
        return next_act

    def _sample_indices(self) -> np.ndarray:
        """Each seed's minibatch slots [S, B] ([S, U, B] with U updates per step), drawn as ``_sample`` draws."""
        u, b = self.cfg.updates_per_step, self.cfg.batch_size
        per_lane = [np.stack([lane.buffer.sample_indices(b) for _ in range(u)]) for lane in self.lanes]
        return np.stack([p[0] if u == 1 else p for p in per_lane])

    def _sample(self) -> dict[str, np.ndarray]:
        """Each seed's minibatch, stacked [S, B, ...]; with U updates per step, U of them [S, U, B, ...]."""
        u, b = self.cfg.updates_per_step, self.cfg.batch_size
        per_lane = []
        for lane in self.lanes:
            draws = [lane.buffer.sample(b) for _ in range(u)]  # in the order U separate updates draw them
            per_lane.append(draws[0] if u == 1 else {k: np.stack([d[k] for d in draws]) for k in draws[0]})
        return {k: _stack([p[k] for p in per_lane]) for k in per_lane[0]}

    # --- what each event writes, through the lanes' recorders

    def _zero_acc(self) -> dict[str, Any]:
        import jax.numpy as jnp

        n = len(self.lanes)
        return {
            k: (jnp.zeros((n, *s), jnp.float32), jnp.zeros((n, *s), jnp.int32)) for k, s in self.metric_shapes.items()
        }

    def _metric_means(self) -> list[dict[str, float]]:
        """Each seed's metrics averaged over the logging window so far."""
        sums = {k: (np.asarray(s), np.asarray(n)) for k, (s, n) in self.acc.items()}
        out: list[dict[str, float]] = [{} for _ in self.lanes]
        for k, (s, n) in sums.items():
            mean = np.where(n > 0, s / np.maximum(n, 1), np.nan)
            for i, m in enumerate(mean):
                if m.shape == ():
                    out[i][k] = float(m)
                else:
                    out[i].update({f"{k}_{j + 1}": float(v) for j, v in enumerate(m)})
        return out

    def _postfix(self, sps: float | None) -> str:
        # progress.csv's sps: environment steps per second of training time (evaluations and checkpoints left out)
        parts = [] if sps is None else [f"{sps:.0f} steps/s training"]
        evals = [lane.last_eval for _, lane in self._live() if lane.last_eval is not None]
        if evals:
            parts.append(f"eval {np.mean(evals):.1f}" + (f" (mean of {len(evals)} seeds)" if len(evals) > 1 else ""))
        return ", ".join(parts)

    def _log_progress(self, sps: float, updates: int) -> None:
        means = self._metric_means() if updates else [{} for _ in self.lanes]
        self.acc = self._zero_acc()
        for i, lane in self._live():
            metrics = means[i]
            returns, lengths = lane.window_returns, lane.window_lengths
            row: dict[str, Any] = {
                "step": self.clock.step,
                "wall_time": round(self.clock.train_time, 3),
                "sps": round(sps, 2),
                "updates": updates,
                "episodes": lane.episode,
                "train_return": float(np.mean(returns)) if returns else "",
                "train_length": float(np.mean(lengths)) if lengths else "",
                **metrics,
            }
            lane.window_returns, lane.window_lengths = [], []
            if self._check_finite(lane, metrics):
                lane.record.progress(row)

    def _check_finite(self, lane: _Lane, metrics: dict[str, float], also: tuple[str, ...] = ()) -> bool:
        """Stop a seed whose loss, Q-value, temperature... (or, via ``also``, action) is non-finite.

        Its ``divergence.json`` and status say so and its last good checkpoint is kept; the other seeds of
        a population go on, and the run ends with DivergenceError once they are done.
        """
        sparse = self.agent.sparse_metrics
        bad = [*also, *(k for k, v in metrics.items() if k not in sparse and not math.isfinite(v))]
        if not bad:
            return True
        lane.diverged = True
        lane.divergence = lane.record.divergence(self.clock.step, bad, metrics)
        lane.record.status("diverged", self.clock, lane.last_eval)
        if len(self.lanes) > 1:  # the others go on; a run alone says it once, in the DivergenceError
            log.error("seed %d: %s", lane.cfg.seed, lane.divergence)
        return False

    def _evaluate(self) -> None:
        from dpsac.evaluate import eval_seed, run_episodes

        rows = []
        for i, lane in self._live():
            t = time.perf_counter()
            policy = self._lane_of(self.agent.policy_params(self.state), i)

            def act(o: np.ndarray, policy: Any = policy) -> np.ndarray:
                return np.asarray(self._greedy(policy, o))

            returns, lengths = run_episodes(act, lane.eval_env, self.cfg.eval_episodes, eval_seed(lane.cfg.seed))
            row = eval_row(self.clock.step, returns, lengths, self.clock.train_time)
            if self.cfg.bias_episodes:
                row.update(self._bias(i, lane))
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

    def _bias(self, i: int, lane: _Lane) -> dict[str, Any]:
        """The estimation-bias diagnostic's eval.csv figures for seed ``i`` at this step (``dpsac.bias``)."""
        import jax

        from dpsac import bias

        state = self._lane_of(self.state, i)
        key = jax.random.PRNGKey(bias.key_seed(lane.cfg.seed, self.clock.step))

        def probe(obs: np.ndarray) -> bias.Probe:
            nonlocal key
            p, key = self._probe(state, obs, key)
            p = jax.device_get(p)
            return bias.Probe(p.act, float(p.logp), float(p.alpha), p.q, int(p.member), p.member_logp)

        episodes = bias.run_episodes(probe, lane.eval_env, self.cfg.bias_episodes, bias.seed(lane.cfg.seed))
        stochastic = self.cfg.algo != "td3"
        return bias.summarise(episodes, self.cfg.gamma, self.agent.k, stochastic, self.cfg.reward_scale)

    def _checkpoint(self) -> None:
        for i, lane in self._live():
            arrays = runs.flatten_named(self._lane_of(self.state, i), "agent")
            contents = lane.buffer.state_arrays() if self.store is None else self.store.lane_arrays(i, lane.buffer.size)
            arrays.update({f"buffer.{k}": v for k, v in contents.items()})
            arrays["act_key"] = np.asarray(self.act_key[i])
            meta = {
                "episode": lane.episode,
                "last_eval": lane.last_eval,
                "buffer": lane.buffer.state_meta(),
                "warmup_rng": lane.warmup_rng.bit_generator.state,
            }
            lane.record.checkpoint(self.clock, arrays, meta)

    def _restore(self) -> None:
        """Continue from the checkpoint every seed holds (``runs.population_resume_step``), logs cut back to it."""
        import jax
        import jax.numpy as jnp

        step = runs.population_resume_step(
            [lane.cfg.seed for lane in self.lanes], [lane.run_dir for lane in self.lanes]
        )
        if step is None:
            # killed before a first checkpoint: nothing to continue, so start again and keep no stale rows
            for lane in self.lanes:
                log.warning("%s has no checkpoint to continue: starting it again from step 0", lane.run_dir)
                runs.truncate_logs(lane.run_dir, 0)
            return
        states, act_keys, metas = [], [], []
        for i, lane in enumerate(self.lanes):
            # one seed alone takes its newest valid checkpoint (falling back past a corrupt one)
            arrays, meta = runs.load_checkpoint(lane.run_dir, step if len(self.lanes) > 1 else None)
            if len(self.lanes) > 1 and runs.checkpoint_steps(lane.run_dir)[0] != step:
                log.warning("%s goes back to its checkpoint at step %d, where all seeds have one", lane.run_dir, step)
            try:
                states.append(runs.unflatten_named(self._lane_of(self.state, i), arrays, "agent"))
                contents = {k[len("buffer.") :]: v for k, v in arrays.items() if k.startswith("buffer.")}
                lane.buffer.load_state(contents, meta["buffer"])
                if self.store is not None:
                    self.store.load_lane(i, contents)
                act_keys.append(jnp.asarray(arrays["act_key"]))
                lane.warmup_rng.bit_generator.state = meta["warmup_rng"]
            except (KeyError, ValueError, TypeError) as e:
                raise ConfigError(
                    f"the checkpoint in {str(lane.run_dir)!r} does not fit this configuration: {e}"
                ) from e
            # the interrupted episode cannot be restored (the simulator's state is not saved): start the next one
            lane.episode = int(meta["episode"]) + 1
            lane.last_eval = meta["last_eval"]
            metas.append(meta)
        self.state = jax.tree.map(lambda *xs: jnp.stack(xs), *states)
        self.act_key = jnp.stack(act_keys)
        meta = metas[0]
        self.clock = runs.Clock(int(meta["step"]), float(meta["train_time"]), meta["compile_s"])
        for lane in self.lanes:
            runs.truncate_logs(lane.run_dir, self.clock.step)
            log.info("resumed %s at step %d", lane.run_dir, self.clock.step)


Learn = Callable[[Any, dict[str, Any], dict[str, Any]], tuple[Any, dict[str, Any]]]


def learn_fn(agent: Agent) -> Learn:
    """One update that also adds its metrics to the logging window's sums and counts: (state, batch, acc)."""
    import jax.numpy as jnp

    def learn(state: Any, batch: dict[str, Any], acc: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        # A sparse metric (TD3's policy loss, NaN on steps without an actor update) counts only where
        # present; any other NaN stays NaN and stops the run.
        state, metrics = agent.update(state, batch)
        new = {}
        for k, v in metrics.items():
            present = ~jnp.isnan(v) if k in agent.sparse_metrics else jnp.ones_like(v, bool)
            new[k] = (acc[k][0] + jnp.where(present, v, 0.0), acc[k][1] + present)
        return state, new

    return learn


def scan_learn(learn: Learn) -> Learn:
    """``learn`` over U minibatches stacked on a leading axis, as one ``lax.scan``: the same as U calls."""
    import jax

    def many(state: Any, batches: dict[str, Any], acc: dict[str, Any]) -> tuple[Any, dict[str, Any]]:
        def body(carry: tuple[Any, Any], batch: dict[str, Any]) -> tuple[tuple[Any, Any], None]:
            state, acc = carry
            return learn(state, batch, acc), None

        (state, acc), _ = jax.lax.scan(body, (state, acc), batches)
        return state, acc

    return many


def _over_lanes(f: Callable[..., Any], n: int) -> Callable[..., Any]:
    """``f`` mapped over the leading (seed) axis of every argument and result.

    One seed calls ``f`` itself on the squeezed arrays: a vmap over one lane measured up to 15% slower
    on CPU, and the squeeze is free inside the jit.
    """
    import jax

    if n > 1:
        return jax.vmap(f)

    def one(*args: Any) -> Any:
        return jax.tree.map(lambda x: x[None], f(*jax.tree.map(lambda x: x[0], args)))

    return one


def buffer_on_device(cfg: Config) -> bool:
    """Config.buffer_device resolved: auto puts the buffer on the device where JAX runs on a GPU."""
    if cfg.buffer_device != "auto":
        return cfg.buffer_device == "device"
    import jax

    return jax.default_backend() not in ("cpu",)


def _stack(arrays: list[np.ndarray]) -> np.ndarray:
    """The seeds' arrays along a new leading axis; one seed's is a view, not a copy."""
    return arrays[0][None] if len(arrays) == 1 else np.stack(arrays)


def _progress_bar(total: int, initial: int, enabled: bool) -> Any:
    from tqdm import tqdm

    # disable=None turns the bar off where stderr is not a terminal (CI logs, sweeps). One speed only: tqdm's own
    # rate (wall clock, evaluations included) is left out of the bar; the postfix gives progress.csv's sps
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


def train(
    cfg: Config,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    env: gym.Env | EnvFactory | None = None,
    callbacks: Sequence[EvalCallback] = (),
) -> Path:
    """Train one run and return its run directory, ``<cfg.out>/<cfg.env>/<label>/seed_<cfg.seed>/``.

    What ``dpsac train`` does, from the same ``Config``. The run directory receives ``config.json``,
    ``eval.csv``, ``progress.csv``, TensorBoard events, ``status.json``, the resumable checkpoint and, at the
    end, the final policy (``policy.safetensors`` + ``policy.json``, which ``load_policy`` reads).

    Args:
        cfg: the run's configuration; its ``None`` defaults are resolved here.
        resume: continue the run in the run directory from its latest checkpoint (a fresh start where the
            directory is empty); its configuration must match the saved one, except for the keys that may
            change (``total_steps``, ``device``, ``threads``, ``out`` and the W&B settings).
        overwrite: delete the run directory's contents and start again.
        progress: show a progress bar on stderr (only where it is a terminal).
        env: an environment factory (preferred: called for the training and the evaluation environment) or
            instance, instead of the Gymnasium id; ``cfg.env`` then only names the run directory.
        callbacks: called after each evaluation with its eval.csv row (plus ``run_dir``); one that returns
            ``False`` stops the run there (it is checkpointed and its policy written; ``resume=True`` goes on).

    Returns:
        The run directory.

    Raises:
        ConfigError: a bad value (of ``cfg``, the task or the run directory), before anything is written;
            also a directory that already holds a run while neither ``resume`` nor ``overwrite`` is given.
        DivergenceError: a loss, Q-value, temperature or action became non-finite; the run stopped with
            ``divergence.json`` and keeps its last good checkpoint.
        Interrupted: SIGTERM or a first Ctrl-C; the run checkpointed at the end of its step and stopped.
    """
    return train_population(
        cfg, [cfg.seed], resume=resume, overwrite=overwrite, progress=progress, env=env, callbacks=callbacks
    )[0]


def train_population(
    cfg: Config,
    seeds: Sequence[int],
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    env: EnvFactory | gym.Env | None = None,
    callbacks: Sequence[EvalCallback] = (),
) -> list[Path]:
    """Train one run per seed in one process, their networks stacked, and return their run directories.

    What ``dpsac train --seeds`` does. The seeds' networks are stacked along a leading axis and updated by
    one vmapped update. Each seed has its own task, buffer and random streams and writes
    ``<out>/<env>/<algo>/seed_<k>/`` exactly as ``train`` with that seed would; its results match a run alone
    to float rounding (the stacked matmuls may round differently), and its checkpoint is an ordinary run's.

    Args:
        cfg: the configuration every seed shares; ``cfg.seed`` is ignored.
        seeds: one or more distinct seeds.
        resume: continue every seed at the newest step all of them hold a checkpoint of.
        overwrite: delete the seeds' run directories and start again.
        progress: show a progress bar on stderr (only where it is a terminal).
        env: a Gymnasium id's replacement as in ``train``, but a factory: one instance cannot serve
            several seeds.
        callbacks: as in ``train``, called for each seed's row; one that returns ``False`` stops every seed
            at that evaluation.

    Returns:
        The run directories, in the order of ``seeds``.

    Raises:
        ConfigError: bad input as in ``train``, repeated seeds, or a population of which only some seeds
            have a run to resume.
        DivergenceError: at the end, if any seed diverged; a seed that diverges stops alone and the others
            go on.
        Interrupted: as in ``train``; every seed checkpoints.
    """
    seeds = list(seeds)
    if not seeds or len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds={seeds} is invalid: give one or more distinct seeds")
    if cfg.env_processes and env is not None:
        _check_sendable(env)
    if isinstance(env, gym.Env) and len(seeds) > 1:
        raise ConfigError(
            f"env={env!r} is invalid for {len(seeds)} seeds: one instance cannot serve several; pass a factory"
        )
    cfgs = [resolve(dataclasses.replace(cfg, seed=s)) for s in seeds]
    run_dirs = [runs.run_dir_for(c.out, c) for c in cfgs]
    resuming = [
        runs.prepare_run_dir(d, c, resume=resume, overwrite=overwrite) for c, d in zip(cfgs, run_dirs, strict=True)
    ]
    if len(set(resuming)) > 1:
        fresh = [c.seed for c, r in zip(cfgs, resuming, strict=True) if not r]
        raise ConfigError(
            f"cannot resume this population: seeds {fresh} have no run to resume while the others do; "
            "resume the others alone (--seed K --resume) or start all again with --overwrite"
        )
    devices.configure_threads(cfgs[0].threads, cfgs[0].device)
    import jax

    dev = devices.select_device(cfgs[0].device)
    with contextlib.suppress(Exception):  # a cache is an optimisation: never fail a run over it
        devices.enable_compilation_cache()
    if env is None or not isinstance(env, gym.Env):
        probe, spaces = make_env(cfg.env if env is None else env)  # check the task before anything is written
        probe.close()
    else:
        spaces = check_spaces(cfg.env, env)
    target_entropy = -spaces.act_dim if cfg.target_entropy is None else cfg.target_entropy
    for c, run_dir, resumed in zip(cfgs, run_dirs, resuming, strict=True):
        if overwrite:
            runs.clear_run_dir(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        if not resumed:
            derived: dict[str, Any] = {
                "target_entropy": target_entropy,
                "polyak": c.polyak,
                "spaces": spaces.to_dict(),
                "device": str(dev),
            }
            if len(seeds) > 1:
                derived["population"] = seeds  # trained together, in one process
            runs.atomic_write_json(run_dir / "config.json", runs.provenance(c, derived))
    if cfgs[0].impl == "sb3":
        from dpsac.sb3 import train_sb3

        for c, run_dir, resumed in zip(cfgs, run_dirs, resuming, strict=True):  # SB3 trains one seed at a time
            train_sb3(c, run_dir, resume=resumed)
        return run_dirs
    with jax.default_device(dev):
        trainer = Trainer(cfgs, run_dirs, resume=resuming[0], progress=progress, env=env, callbacks=callbacks)
        with deferred_signals(trainer):
            trainer.run()
    return run_dirs


def _check_sendable(env: gym.Env | EnvFactory) -> None:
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


class Stoppable(Protocol):
    signal: int | None  # the signal that asked the run to stop after its current step


@contextlib.contextmanager
def deferred_signals(trainer: Stoppable) -> Iterator[None]:
    """SIGTERM (a pre-empted node), SIGUSR2 (what a Slurm job is sent before its time limit or pre-emption, with
    ``--signal``) and a first Ctrl-C ask the run to checkpoint and stop after its current step.

    A second Ctrl-C interrupts at once. Outside the main thread signals cannot be caught; nothing is changed.
    """
    import threading

    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum: int, frame: Any) -> None:
        if trainer.signal is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        trainer.signal = signum
        log.warning("%s received: stopping after the current step", signal.Signals(signum).name)

    caught = [signal.SIGTERM, signal.SIGINT, *([signal.SIGUSR2] if hasattr(signal, "SIGUSR2") else [])]
    previous = {s: signal.signal(s, handler) for s in caught}
    try:
        yield
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


__all__ = ["ConfigError", "DivergenceError", "Interrupted", "Trainer", "train", "train_population"]
