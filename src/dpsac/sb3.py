"""Stable-Baselines3's SAC and TD3 at dpsac's settings, written as dpsac run directories (``impl = "sb3"``).

The parity check of dpsac's agents: the same configuration trains SB3's implementation, and its runs are
evaluated by dpsac's own protocol (the same evaluation seeds, episodes and steps) into the same files
(``config.json``, ``status.json``, ``eval.csv``, ``progress.csv`` with what SB3's logger holds in dpsac's names,
and the final ``policy.safetensors``), so that ``dpsac report`` draws them beside ours and ``dpsac eval`` runs
their policies.
``sb3_model`` is the one place where dpsac's settings are mapped to SB3's; what cannot be mapped is
refused there (``check_sb3``), before anything is written. Needs the ``[bench]`` extra.

An SB3 run checkpoints as a dpsac run does (``checkpoint_every``, and at SIGTERM, SIGUSR2 or a first Ctrl-C), in
the same two-generation, checksummed format: every state dict SB3 saves itself (networks, targets, optimisers)
and its temperature, the filled part of its replay buffer, its counters and its random generators (torch's,
numpy's, Python's, the action space's). ``--resume`` continues it from there, in a new episode (as a dpsac
run: the simulator's state is not saved).
"""

from __future__ import annotations

import importlib.util
import logging
import random
import time
from pathlib import Path
from typing import Any, cast

import numpy as np

from dpsac import runs
from dpsac.config import Config, ConfigError
from dpsac.envs import make_env
from dpsac.evaluate import EVAL_COLUMNS, eval_row, eval_seed, run_episodes
from dpsac.policy import save_agent_policy

log = logging.getLogger("dpsac")


def check_sb3(cfg: Config) -> None:
    """Refuse, in one line, a configuration SB3 cannot train as dpsac would."""
    if importlib.util.find_spec("stable_baselines3") is None:
        raise ConfigError("impl=sb3 needs Stable-Baselines3, which is not installed: pip install 'dpsac[bench]'")
    if cfg.algo not in ("sac", "td3"):
        raise ConfigError(f"impl=sb3 is invalid with algo={cfg.algo!r}: Stable-Baselines3 has sac and td3")
    lrs = {"actor_lr": cfg.actor_lr, "critic_lr": cfg.critic_lr}
    if cfg.algo == "sac" and cfg.autotune:
        lrs["alpha_lr"] = cfg.alpha_lr
    if len(set(lrs.values())) > 1:
        raise ConfigError(f"impl=sb3 is invalid with {lrs}: Stable-Baselines3 uses one learning rate for all of them")
    if cfg.algo == "sac" and cfg.target_update_interval != 1:
        # SB3 tests gradient_step % interval within one train() call, whose gradient_step is always 0 here
        raise ConfigError(
            f"impl=sb3 is invalid with target_update_interval={cfg.target_update_interval!r}: at one gradient "
            "step per train() call Stable-Baselines3 updates its targets every step"
        )
    if cfg.reward_scale != 1.0:
        raise ConfigError(f"impl=sb3 is invalid with reward_scale={cfg.reward_scale!r}: Stable-Baselines3 has none")
    if cfg.algo == "sac" and cfg.tanh_eps not in (0.0, 1e-6):
        raise ConfigError(f"impl=sb3 is invalid with tanh_eps={cfg.tanh_eps!r}: Stable-Baselines3's is 1e-6")
    if cfg.matmul_dtype != "float32":
        raise ConfigError(f"impl=sb3 is invalid with matmul_dtype={cfg.matmul_dtype!r}: Stable-Baselines3 runs float32")
    if cfg.bias_episodes:
        raise ConfigError(
            f"impl=sb3 is invalid with bias_episodes={cfg.bias_episodes!r}: the bias diagnostic reads dpsac's critics"
        )


def sb3_model(cfg: Config, env: Any) -> Any:
    """SB3's SAC or TD3 with dpsac's settings, one to one (see docs/parity.md for what each one means there).

    ``env``: the training environment as dpsac makes it (actions rescaled to [-1, 1]).
    """
    import stable_baselines3 as sb3
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise

    check_sb3(cfg)
    common: dict[str, Any] = {
        "learning_rate": cfg.actor_lr,
        "buffer_size": cfg.buffer_size,
        "learning_starts": cfg.exploration_steps,  # uniform random actions before, as ours
        "batch_size": cfg.batch_size,
        "tau": cfg.tau,
        "gamma": cfg.gamma,
        "train_freq": 1,
        "gradient_steps": cfg.updates_per_step,
        "policy_kwargs": {"net_arch": list(cfg.hidden)},  # the same widths for actor and critics
        "seed": cfg.seed,
        "device": "cuda" if cfg.device == "cuda" else "cpu",
        "verbose": 0,
    }
    model: sb3.SAC | sb3.TD3
    if cfg.algo == "sac":
        model = sb3.SAC(
            "MlpPolicy",
            env,
            ent_coef=f"auto_{cfg.init_alpha}" if cfg.autotune else cfg.init_alpha,
            target_entropy="auto" if cfg.target_entropy is None else cfg.target_entropy,  # auto: -dim(A)
            target_update_interval=cfg.target_update_interval,
            **common,
        )
    else:
        act_dim = int(np.prod(env.action_space.shape))
        model = sb3.TD3(
            "MlpPolicy",
            env,
            action_noise=NormalActionNoise(np.zeros(act_dim), cfg.exploration_noise * np.ones(act_dim)),
            policy_delay=cfg.policy_delay,
            target_policy_noise=cfg.policy_noise,
            target_noise_clip=cfg.noise_clip,
            **common,
        )
    # a logger with no outputs: left to itself, SB3's learn() makes an empty SB3-<time> folder in the system's
    # temporary directory for every run; the run's results go to its run directory, by dpsac's own writers
    model.set_logger(Logger(folder=None, output_formats=[]))
    return model


def policy_layers(model: Any) -> list[dict[str, np.ndarray]]:
    """SB3's deterministic policy in dpsac's layout (``{"w": [1, in, out], "b": [1, out]}`` per layer), for
    ``policy.safetensors``: SAC's separate mean and log-std heads become our one head of 2 x dim(A) outputs."""
    import torch

    def linears(module: Any) -> list[Any]:
        return [m for m in module.modules() if isinstance(m, torch.nn.Linear)]

    def layer(*heads: Any) -> dict[str, np.ndarray]:
        w = np.concatenate([h.weight.detach().cpu().numpy().T for h in heads], axis=1)
        b = np.concatenate([h.bias.detach().cpu().numpy() for h in heads])
        return {"w": w[None], "b": b[None]}

    if hasattr(model.actor, "latent_pi"):  # SAC: latent layers, then mean | log_std
        return [layer(h) for h in linears(model.actor.latent_pi)] + [layer(model.actor.mu, model.actor.log_std)]
    return [layer(h) for h in linears(model.actor.mu)]  # TD3: tanh(mu(s))


BUFFER_FIELDS = ("observations", "next_observations", "actions", "rewards", "dones", "timeouts")


def _state_names(model: Any) -> tuple[list[str], list[str]]:
    """What SB3 itself saves of ``model``: its state dicts (policy, optimisers) and its bare tensors (SAC's
    log-temperature), by attribute path."""
    names: tuple[list[str], list[str]] = model._get_torch_save_params()
    return names


def checkpoint_arrays(model: Any) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Everything a resumed SB3 run needs, as named arrays and JSON metadata (``runs.save_checkpoint``'s input)."""
    import torch
    from stable_baselines3.common.save_util import recursive_getattr

    arrays: dict[str, np.ndarray] = {}
    dicts, tensors = _state_names(model)
    for name in dicts:
        obj = recursive_getattr(model, name)
        if isinstance(obj, torch.optim.Optimizer):  # its hyperparameters come from the configuration again
            for pid, slots in obj.state_dict()["state"].items():
                for k, v in slots.items():
                    arrays[f"{name}|state|{pid}|{k}"] = torch.as_tensor(v).detach().cpu().numpy()
        else:
            arrays.update({f"{name}|{k}": v.detach().cpu().numpy() for k, v in obj.state_dict().items()})
    for name in tensors:
        arrays[f"var|{name}"] = recursive_getattr(model, name).detach().cpu().numpy()
    rb = model.replay_buffer
    filled = rb.buffer_size if rb.full else rb.pos
    arrays.update({f"buffer|{f}": getattr(rb, f)[:filled] for f in BUFFER_FIELDS})
    arrays["rng|torch"] = torch.get_rng_state().numpy()
    kind, keys, pos, has_gauss, cached = cast(tuple[str, np.ndarray, int, int, float], np.random.get_state())
    arrays["rng|numpy"] = keys  # SB3 samples its minibatches from numpy's global generator
    meta = {
        "impl": "sb3",
        "buffer": {"pos": int(rb.pos), "full": bool(rb.full)},
        "n_updates": int(model._n_updates),
        "episode_num": int(model._episode_num),
        "numpy_rng": [kind, int(pos), int(has_gauss), float(cached)],
        "python_rng": random.getstate(),
        "action_space_rng": model.action_space.np_random.bit_generator.state,
    }
    return arrays, meta


def restore(model: Any, arrays: dict[str, np.ndarray], meta: dict[str, Any], step: int) -> None:
    """Put ``checkpoint_arrays``' contents back into a model built from the same configuration."""
    import torch
    from stable_baselines3.common.save_util import recursive_getattr

    def tensor(name: str, like: Any) -> Any:
        if name not in arrays:
            raise ValueError(f"checkpoint lacks {name!r}")
        a = torch.as_tensor(arrays[name])
        if tuple(a.shape) != tuple(like.shape):
            raise ValueError(f"checkpoint {name!r} has shape {list(a.shape)}, expected {list(like.shape)}")
        return a.to(like.device, like.dtype)

    dicts, tensors = _state_names(model)
    for name in dicts:
        obj = recursive_getattr(model, name)
        if isinstance(obj, torch.optim.Optimizer):
            sd = obj.state_dict()
            prefix = f"{name}|state|"
            state: dict[int, dict[str, Any]] = {}
            for key in (k for k in arrays if k.startswith(prefix)):
                pid, slot = key[len(prefix) :].split("|")
                value = torch.as_tensor(arrays[key])
                state.setdefault(int(pid), {})[slot] = value.reshape(()) if slot == "step" else value  # stored [1]
            sd["state"] = state
            obj.load_state_dict(sd)
        else:
            own = obj.state_dict()
            obj.load_state_dict({k: tensor(f"{name}|{k}", v) for k, v in own.items()})
    with torch.no_grad():
        for name in tensors:  # in place: the temperature's optimiser holds this very tensor
            var = recursive_getattr(model, name)
            var.copy_(tensor(f"var|{name}", var))
    rb = model.replay_buffer
    for f in BUFFER_FIELDS:
        part = arrays[f"buffer|{f}"]
        getattr(rb, f)[: len(part)] = part
    rb.pos, rb.full = int(meta["buffer"]["pos"]), bool(meta["buffer"]["full"])
    model.num_timesteps, model._n_updates = step, int(meta["n_updates"])
    model._episode_num = int(meta["episode_num"])
    torch.set_rng_state(torch.as_tensor(arrays["rng|torch"]))
    kind, pos, has_gauss, cached = meta["numpy_rng"]
    np.random.set_state((kind, arrays["rng|numpy"], pos, has_gauss, cached))
    version, internal, gauss = meta["python_rng"]
    random.setstate((version, tuple(internal), gauss))
    model.action_space.np_random.bit_generator.state = meta["action_space_rng"]


def progress_columns(cfg: Config) -> list[str]:
    """progress.csv's columns for an SB3 run: dpsac's own, where SB3's logger holds the same quantity."""
    sac = ["alpha", "alpha_loss", "critic_loss", "entropy", "policy_loss"]
    metrics = sac if cfg.algo == "sac" else ["critic_loss", "policy_loss"]
    return ["step", "wall_time", "sps", "updates", "episodes", "train_return", "train_length", *metrics]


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


class _Window:
    """progress.csv's current row: the updates' metrics (weighted by their gradient steps) and the episodes
    that ended since the last row."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.counts: dict[str, int] = {}
        self.updates = 0
        self.returns: list[float] = []
        self.lengths: list[int] = []

    def add(self, metrics: dict[str, float], n: int) -> None:
        self.updates += n
        for k, v in metrics.items():
            self.sums[k] = self.sums.get(k, 0.0) + n * v
            self.counts[k] = self.counts.get(k, 0) + n

    def row(self) -> dict[str, Any]:
        return {
            "updates": self.updates,
            "train_return": float(np.mean(self.returns)) if self.returns else "",
            "train_length": float(np.mean(self.lengths)) if self.lengths else "",
            **{k: self.sums[k] / self.counts[k] for k in self.sums},
        }


class _Stop:
    """The signal that asked the run to stop (``train.deferred_signals`` sets it), or None."""

    signal: int | None = None


def train_sb3(cfg: Config, run_dir: Path, resume: bool = False) -> None:
    """Train SB3's agent for ``cfg`` into ``run_dir`` (its config.json already written): eval.csv by dpsac's
    protocol at every ``eval_every`` steps and at the end, status.json and the checkpoint as a dpsac run keeps
    them. ``resume``: continue from the run's checkpoint (none: start again)."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    from dpsac.train.signals import Interrupted, deferred_signals

    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    env, spaces = make_env(cfg.env, cfg.seed)
    eval_env, _ = make_env(cfg.env)
    model = sb3_model(cfg, env)
    start, train_time, last_eval = 0, 0.0, None
    if resume and runs.find_checkpoint(run_dir) is None:
        log.warning("%s has no checkpoint to continue: starting it again from step 0", run_dir)
    elif resume:
        arrays, meta = runs.load_checkpoint(run_dir)
        start, train_time, last_eval = int(meta["step"]), float(meta["train_time"]), meta["last_eval"]
        try:
            restore(model, arrays, meta, start)
        except (KeyError, ValueError, TypeError, RuntimeError) as e:
            raise ConfigError(f"the checkpoint in {str(run_dir)!r} does not fit this configuration: {e}") from e
        # the interrupted episode cannot be restored: the next one starts from a seed of its own
        model.env.seed(int(np.random.SeedSequence([cfg.seed, start]).generate_state(1)[0]))
        log.info("resumed %s at step %d (sb3)", run_dir, start)
    runs.truncate_logs(run_dir, start)
    eval_log = runs.CSVLog(run_dir / "eval.csv", EVAL_COLUMNS)
    progress_log = runs.CSVLog(run_dir / "progress.csv", progress_columns(cfg))
    t_start = time.perf_counter()
    spent_evaluating = 0.0
    stop = _Stop()

    def trained_for() -> float:
        return train_time + time.perf_counter() - t_start - spent_evaluating

    def write_status(state: str, step: int, error: str | None = None) -> None:
        t = trained_for()
        runs.atomic_write_json(
            run_dir / "status.json",
            {
                "state": state,
                "step": step,
                "total_steps": cfg.total_steps,
                "last_eval": last_eval,
                "train_time_s": round(t, 3),
                "sps": round(step / t, 2) if t > 0 else None,
                "impl": "sb3",
                "error": error,
                "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            },
        )

    def checkpoint(step: int) -> None:
        arrays, meta = checkpoint_arrays(model)
        runs.save_checkpoint(
            run_dir, arrays, {"step": step, "train_time": trained_for(), "last_eval": last_eval, **meta}
        )

    class Evaluate(BaseCallback):
        """dpsac's schedule around SB3's loop: at each step (before SB3's update of that step), the evaluation;
        between steps (after the update, the step's transition stored), the checkpoint, and the stop."""

        def __init__(self) -> None:
            super().__init__()
            self.halted_at: int | None = None
            self.n_updates = int(model._n_updates)  # SB3's count of gradient steps, as of the last row
            self.window, self.window_start, self.window_time = _Window(), start, train_time

        def _on_rollout_start(self) -> None:
            step = int(self.num_timesteps)
            self._log_progress(step)
            if step != start and (step % cfg.checkpoint_every == 0 or stop.signal is not None):
                checkpoint(step)
            if stop.signal is not None:
                self.halted_at = step

        def _log_progress(self, step: int) -> None:
            """After the update of ``step`` (SB3 updates after each step's transition is stored): its metrics
            into the window, and every ``log_every`` steps the window as a progress.csv row."""
            now = int(model._n_updates)
            if now > self.n_updates:
                metrics = train_metrics(model, model.logger.name_to_value, range(self.n_updates + 1, now + 1))
                self.window.add(metrics, now - self.n_updates)
                self.n_updates = now
            if step == start or (step % cfg.log_every != 0 and step != cfg.total_steps):
                return
            t = trained_for()
            sps = round((step - self.window_start) / (t - self.window_time), 2) if t > self.window_time else ""
            row = {"step": step, "wall_time": round(t, 3), "sps": sps, "episodes": model._episode_num}
            progress_log.append({**row, **self.window.row()})
            self.window, self.window_start, self.window_time = _Window(), step, t

        def _on_step(self) -> bool:
            nonlocal spent_evaluating, last_eval
            if self.halted_at is not None:
                return False  # this step is not stored: the checkpoint holds the one before it
            for info in self.locals["infos"]:  # SB3's Monitor adds the episode's return and length at its end
                if "episode" in info:
                    self.window.returns.append(float(info["episode"]["r"]))
                    self.window.lengths.append(int(info["episode"]["l"]))
            step = int(self.num_timesteps)
            if step % cfg.eval_every != 0 and step != cfg.total_steps:
                return True
            t = time.perf_counter()

            def act(obs: np.ndarray) -> np.ndarray:
                return np.asarray(model.predict(obs, deterministic=True)[0])

            returns, lengths = run_episodes(act, eval_env, cfg.eval_episodes, eval_seed(cfg.seed))
            spent_evaluating += time.perf_counter() - t
            last_eval = float(np.mean(returns))
            eval_log.append(eval_row(step, returns, lengths, trained_for()))
            log.info("step %d: eval return %.1f +- %.1f (sb3)", step, last_eval, float(np.std(returns)))
            write_status("running", step)
            return True

    write_status("running", start)
    callback = Evaluate()
    try:
        with deferred_signals(stop):
            model.learn(
                total_timesteps=cfg.total_steps - start,
                callback=callback,
                reset_num_timesteps=start == 0,
                progress_bar=False,
            )
        if callback.halted_at is not None:
            assert stop.signal is not None
            raise Interrupted(stop.signal, callback.halted_at)
        callback._log_progress(int(model.num_timesteps))  # the last update's row: no rollout follows it
    except BaseException as e:
        step = callback.halted_at if callback.halted_at is not None else int(model.num_timesteps)
        write_status("interrupted" if isinstance(e, (KeyboardInterrupt, Interrupted)) else "failed", step, str(e))
        raise
    finally:
        eval_log.close()
        progress_log.close()
        env.close()
        eval_env.close()
    # as a dpsac run ends: a checkpoint (a later --resume with more total_steps goes on from it), and the final
    # policy, which load_policy, dpsac eval and dpsac export read
    checkpoint(int(model.num_timesteps))
    save_agent_policy(run_dir, cfg, spaces, policy_layers(model), int(model.num_timesteps))
    write_status("done", int(model.num_timesteps))
