"""Stable-Baselines3's SAC and TD3 at dpsac's settings, written as dpsac run directories (``impl = "sb3"``).

The parity check of dpsac's agents: the same configuration trains SB3's implementation, and its runs are
evaluated by dpsac's own protocol (the same evaluation seeds, episodes and steps) into the same files
(``config.json``, ``status.json``, ``eval.csv``, and the final ``policy.safetensors``), so that ``dpsac report``
draws them beside ours and ``dpsac eval`` runs their policies.
``sb3_model`` is the one place where dpsac's settings are mapped to SB3's; what cannot be mapped is
refused there (``check_sb3``), before anything is written. Needs the ``[bench]`` extra.

SB3 keeps its replay buffer and optimisers in memory only, so an unfinished SB3 run starts again from
step 0 (a sweep does this by itself: it has no checkpoint to resume).
"""

from __future__ import annotations

import importlib.util
import logging
import time
from pathlib import Path
from typing import Any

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


def train_sb3(cfg: Config, run_dir: Path) -> None:
    """Train SB3's agent for ``cfg`` into ``run_dir`` (its config.json already written): eval.csv by dpsac's
    protocol at every ``eval_every`` steps and at the end, status.json as a dpsac run keeps it."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback

    if cfg.threads is not None:
        torch.set_num_threads(cfg.threads)
    env, spaces = make_env(cfg.env, cfg.seed)
    eval_env, _ = make_env(cfg.env)
    model = sb3_model(cfg, env)
    eval_log = runs.CSVLog(run_dir / "eval.csv", EVAL_COLUMNS)
    t_start = time.perf_counter()
    spent_evaluating = 0.0
    last_eval: float | None = None

    def write_status(state: str, step: int, error: str | None = None) -> None:
        train_time = time.perf_counter() - t_start - spent_evaluating
        runs.atomic_write_json(
            run_dir / "status.json",
            {
                "state": state,
                "step": step,
                "total_steps": cfg.total_steps,
                "last_eval": last_eval,
                "train_time_s": round(train_time, 3),
                "sps": round(step / train_time, 2) if train_time > 0 else None,
                "impl": "sb3",
                "error": error,
                "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            },
        )

    class Evaluate(BaseCallback):
        """After each environment step (before SB3's update of that step): evaluate on dpsac's schedule."""

        def _on_step(self) -> bool:
            nonlocal spent_evaluating, last_eval
            step = int(self.num_timesteps)
            if step % cfg.eval_every != 0 and step != cfg.total_steps:
                return True
            t = time.perf_counter()

            def act(obs: np.ndarray) -> np.ndarray:
                return np.asarray(model.predict(obs, deterministic=True)[0])

            returns, lengths = run_episodes(act, eval_env, cfg.eval_episodes, eval_seed(cfg.seed))
            spent_evaluating += time.perf_counter() - t
            last_eval = float(np.mean(returns))
            eval_log.append(eval_row(step, returns, lengths, time.perf_counter() - t_start - spent_evaluating))
            log.info("step %d: eval return %.1f +- %.1f (sb3)", step, last_eval, float(np.std(returns)))
            write_status("running", step)
            return True

    write_status("running", 0)
    try:
        model.learn(total_timesteps=cfg.total_steps, callback=Evaluate(), progress_bar=False)
    except BaseException as e:
        write_status("interrupted" if isinstance(e, KeyboardInterrupt) else "failed", int(model.num_timesteps), str(e))
        raise
    finally:
        eval_log.close()
        env.close()
        eval_env.close()
    # the final policy as a dpsac run's: load_policy, dpsac eval and dpsac export read it
    save_agent_policy(run_dir, cfg, spaces, policy_layers(model), int(model.num_timesteps))
    write_status("done", int(model.num_timesteps))
