"""Ensemble MLPs as pure functions over parameter pytrees with a leading member dimension.

Twin critics are one critic ensemble of 2 members; DP-SAC's policies are one policy ensemble of K
members. Every weight has shape [members, in, out], so one batched matmul per layer serves all members.
"""

from __future__ import annotations

import itertools
import math
from typing import Any

import jax
import jax.numpy as jnp

Array = jax.Array
# An MLP: one {"w": [M, in, out], "b": [M, out]} per layer.
MLP = list[dict[str, Array]]
# The matmul inputs' dtype: None (float32) or jnp.bfloat16 (Config.matmul_dtype)
MatmulDtype = Any


def matmul_dtype(name: str) -> MatmulDtype:
    """Config.matmul_dtype's name -> what ``mlp`` takes."""
    return jnp.bfloat16 if name == "bfloat16" else None


LOG_STD_MIN, LOG_STD_MAX = -20.0, 2.0  # the bounds of SAC's reference implementation
_LOG_2PI = math.log(2.0 * math.pi)
_LOG_2 = math.log(2.0)


def init_mlp(key: Array, n_members: int, sizes: list[int]) -> MLP:
    """PyTorch's default Linear init, U(-1/sqrt(fan_in), 1/sqrt(fan_in)), as SB3 and CleanRL use."""
    layers: MLP = []
    for fan_in, fan_out in itertools.pairwise(sizes):
        key, kw, kb = jax.random.split(key, 3)
        bound = 1.0 / math.sqrt(fan_in)
        w = jax.random.uniform(kw, (n_members, fan_in, fan_out), jnp.float32, -bound, bound)
        b = jax.random.uniform(kb, (n_members, fan_out), jnp.float32, -bound, bound)
        layers.append({"w": w, "b": b})
    return layers


def mlp(params: MLP, x: Array, matmul: MatmulDtype = None) -> Array:
    """x: [B, in] (the same input for every member) or [M, B, in] -> [M, B, out]; ReLU between layers.

    ``matmul``: None multiplies in float32; jnp.bfloat16 casts the matmul inputs alone (the CPU's AMX and the
    GPU's tensor cores run them several times faster), accumulating in float32: parameters, biases, activations
    and everything after the matmul stay float32.
    """
    for i, layer in enumerate(params):
        spec = "bi,mio->mbo" if x.ndim == 2 else "mbi,mio->mbo"
        x = jnp.einsum(spec, x, layer["w"]) if matmul is None else _members_matmul(x, layer["w"], matmul)
        x = x + layer["b"][:, None, :]
        if i < len(params) - 1:
            x = jax.nn.relu(x)
    return x


def _members_matmul(x: Array, w: Array, dtype: MatmulDtype) -> Array:
    """x [B, in] or [M, B, in] times each member's w [M, in, out] -> [M, B, out], inputs in ``dtype``,
    accumulated in float32, as one 2-D matmul per member: XLA's CPU runtime runs 2-D bfloat16 dots on the
    matrix units (AMX), but not every batched layout the gradients take."""
    m = w.shape[0]
    xs = [x] * m if x.ndim == 2 else [x[j] for j in range(m)]
    outs = [jnp.dot(xs[j].astype(dtype), w[j].astype(dtype), preferred_element_type=jnp.float32) for j in range(m)]
    return jnp.stack(outs)


def n_members(params: MLP) -> int:
    return int(params[0]["w"].shape[0])


# --- the squashed-Gaussian policy of SAC: a = tanh(mean + std * eps)


def policy_init(key: Array, n: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> MLP:
    return init_mlp(key, n, [obs_dim, *hidden, 2 * act_dim])


def policy_dist(params: MLP, obs: Array, matmul: MatmulDtype = None) -> tuple[Array, Array]:
    """obs [B, obs_dim] -> (mean, log_std), each [K, B, act_dim]."""
    out = mlp(params, obs, matmul)
    mean, log_std = jnp.split(out, 2, axis=-1)
    return mean, jnp.clip(log_std, LOG_STD_MIN, LOG_STD_MAX)


def squashed_logp(u: Array, mean: Array, log_std: Array) -> Array:
    """log pi(tanh(u)) for pre-squash u ~ N(mean, std): Gaussian log-density minus the tanh log-det.

    log(1 - tanh(u)^2) = 2 * (log 2 - u - softplus(-2u)) is the numerically stable form.
    """
    z = (u - mean) * jnp.exp(-log_std)
    return jnp.sum(-0.5 * (z**2 + _LOG_2PI) - log_std - _tanh_log_det(u), axis=-1)


def _tanh_log_det(u: Array) -> Array:
    return 2.0 * (_LOG_2 - u - jax.nn.softplus(-2.0 * u))


def sample_squashed(mean: Array, log_std: Array, eps: Array, tanh_eps: float = 0.0) -> tuple[Array, Array]:
    """Reparameterised sample: u = mean + std * eps, a = tanh(u); returns (a, log pi(a)) over the last axis.

    The Gaussian term uses eps itself rather than (u - mean) / std: equal in value and gradient, and exact in
    float32 even where std is tiny (the recomputation loses ~0.5 nats at log_std = -20).
    ``tanh_eps`` > 0: the tanh correction as Stable-Baselines3 and CleanRL write it, log(1 - a^2 + tanh_eps) from
    the float32 action, which caps it at log(tanh_eps) per dimension where the action saturates (Config.tanh_eps).
    """
    u = mean + jnp.exp(log_std) * eps
    a = jnp.tanh(u)
    log_det = _tanh_log_det(u) if tanh_eps == 0.0 else jnp.log(1.0 - a**2 + tanh_eps)
    return a, jnp.sum(-0.5 * (eps**2 + _LOG_2PI) - log_std - log_det, axis=-1)


def mean_action(mean: Array, log_std: Array) -> tuple[Array, Array]:
    """The deterministic action tanh(mean) and its log-density (for selecting at evaluation, SPEC A4)."""
    return jnp.tanh(mean), squashed_logp(mean, mean, log_std)


# --- critics Q(s, a) and TD3's deterministic actor


def critic_init(key: Array, n: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> MLP:
    return init_mlp(key, n, [obs_dim + act_dim, *hidden, 1])


def q_values(params: MLP, obs: Array, act: Array, matmul: MatmulDtype = None) -> Array:
    """obs [B, obs_dim], act [B, act_dim] -> [M, B]: every critic member scores the same (s, a)."""
    return mlp(params, jnp.concatenate([obs, act], axis=-1), matmul)[..., 0]


def actor_init(key: Array, n: int, obs_dim: int, act_dim: int, hidden: tuple[int, ...]) -> MLP:
    return init_mlp(key, n, [obs_dim, *hidden, act_dim])


def deterministic_action(params: MLP, obs: Array, matmul: MatmulDtype = None) -> Array:
    """TD3's actor: obs [B, obs_dim] -> tanh(mu(s)) [K, B, act_dim]."""
    return jnp.tanh(mlp(params, obs, matmul))
