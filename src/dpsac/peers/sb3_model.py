"""Stable-Baselines3's model at dpsac's settings: built (the one place dpsac's settings are mapped to SB3's), read
as plain layers, and checkpointed and restored in dpsac's format (every state dict, the temperature, the filled
part of the replay buffer, the counters and the random generators)."""

from __future__ import annotations

import importlib.util
import random
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from dpsac.config import Config, ConfigError


@dataclass(frozen=True)
class SB3Class:
    """What dpsac knows of one of Stable-Baselines3's classes, which an algorithm of the registry names."""

    settings: Callable[[Config, Any], dict[str, Any]]  # its own constructor arguments, from (cfg, env)
    metrics: tuple[str, ...]  # what its logger holds, in dpsac's names (progress.csv's columns)
    sparse: frozenset[str]  # metrics absent from a window without their update: not a divergence


def _sac_settings(cfg: Config, env: Any) -> dict[str, Any]:
    return {
        "ent_coef": f"auto_{cfg.init_alpha}" if cfg.autotune else cfg.init_alpha,
        "target_entropy": "auto" if cfg.target_entropy is None else cfg.target_entropy,  # auto: -dim(A)
        "target_update_interval": cfg.target_update_interval,
    }


def _td3_settings(cfg: Config, env: Any) -> dict[str, Any]:
    from stable_baselines3.common.noise import NormalActionNoise

    act_dim = int(np.prod(env.action_space.shape))
    return {
        "action_noise": NormalActionNoise(np.zeros(act_dim), cfg.exploration_noise * np.ones(act_dim)),
        "policy_delay": cfg.policy_delay,
        "target_policy_noise": cfg.policy_noise,
        "target_noise_clip": cfg.noise_clip,
    }


SB3_CLASSES = {
    "SAC": SB3Class(_sac_settings, ("alpha", "alpha_loss", "critic_loss", "entropy", "policy_loss"), frozenset()),
    # TD3's actor loss is absent from a window without an actor update, as dpsac's
    "TD3": SB3Class(_td3_settings, ("critic_loss", "policy_loss"), frozenset({"policy_loss"})),
}


def sb3_class(cfg: Config) -> tuple[str, SB3Class]:
    """The Stable-Baselines3 class that trains ``cfg.algo`` (the registry's counterpart): its name and what dpsac
    knows of it. A configuration ``check_sb3`` passes has one."""
    from dpsac.agents import algorithm  # here: dpsac.report imports this module (through dpsac.sweep), never agents

    name = algorithm(cfg.algo).sb3
    if name is None or name not in SB3_CLASSES:
        raise ConfigError(f"impl=sb3 is invalid with algo={cfg.algo!r}: Stable-Baselines3 has {_sb3_algos()}")
    return name, SB3_CLASSES[name]


def _sb3_algos() -> str:
    from dpsac.agents import algorithm, names  # as in sb3_class

    return " and ".join(n for n in names() if algorithm(n).sb3 in SB3_CLASSES)


def check_sb3(cfg: Config) -> None:
    """Refuse, in one line, a configuration SB3 cannot train as dpsac would."""
    from dpsac.agents import algorithm  # as in sb3_class

    if importlib.util.find_spec("stable_baselines3") is None:
        raise ConfigError("impl=sb3 needs Stable-Baselines3, which is not installed: pip install 'dpsac[bench]'")
    sb3_class(cfg)
    options = algorithm(cfg.algo).options
    lrs = {"actor_lr": cfg.actor_lr, "critic_lr": cfg.critic_lr}
    if "alpha_lr" in options and cfg.autotune:
        lrs["alpha_lr"] = cfg.alpha_lr
    if len(set(lrs.values())) > 1:
        raise ConfigError(f"impl=sb3 is invalid with {lrs}: Stable-Baselines3 uses one learning rate for all of them")
    if "target_update_interval" in options and cfg.target_update_interval != 1:
        # SB3 tests gradient_step % interval within one train() call, whose gradient_step is always 0 here
        raise ConfigError(
            f"impl=sb3 is invalid with target_update_interval={cfg.target_update_interval!r}: at one gradient "
            "step per train() call Stable-Baselines3 updates its targets every step"
        )
    if cfg.reward_scale != 1.0:
        raise ConfigError(f"impl=sb3 is invalid with reward_scale={cfg.reward_scale!r}: Stable-Baselines3 has none")
    if "tanh_eps" in options and cfg.tanh_eps not in (0.0, 1e-6):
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
    name, cls = sb3_class(cfg)
    model: sb3.SAC | sb3.TD3 = getattr(sb3, name)("MlpPolicy", env, **cls.settings(cfg, env), **common)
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
