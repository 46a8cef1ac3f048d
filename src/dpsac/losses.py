"""Pure functions, one equation each (Algorithm 1 of docs/specification.md; TD3's paper for the td3_ ones).

Shapes: B transitions, K policy members, M (= 2) critic members. An agent's update arranges these
calls and holds no math of its own.
"""

from __future__ import annotations

from typing import Any

import jax
import jax.numpy as jnp

from dpsac import selection
from dpsac.config import Select, SelectScope

Array = jax.Array


def select(logp: Array, rule: Select, scope: SelectScope) -> Array:
    """The selected member m of each transition (Algorithm 1, lines 6, 18, 24). logp [K, B] -> m [B].

    The rule of ``selection.py`` run in JAX: "min-logp" is argmin_k log pi_k(a_k|s) as printed (SPEC A1),
    "max-logp" argmax (least entropy), ties to the first member; scope "sample" per transition, "batch" one
    member for the minibatch by mean log pi (A2).
    """
    return selection.select(logp, rule, scope, jnp)


def gather(x: Array, m: Array) -> Array:
    """x [K, B, ...] -> x[m_b, b] [B, ...]. The gradient of a gather reaches only the selected member."""
    return x[m, jnp.arange(x.shape[1])]


def soft_backup(rew: Array, terminated: Array, q_targ: Array, logp_next: Array, alpha: Array, gamma: float) -> Array:
    """Line 19: y = r + gamma (1 - d) (min_i Qtarg_i(s', a'_m') - alpha e'). q_targ [M, B]; the rest [B]."""
    return rew + gamma * (1.0 - terminated) * (jnp.min(q_targ, axis=0) - alpha * logp_next)


def critic_loss(q: Array, y: Array) -> Array:
    """Line 20: sum over critics of the mean squared error to the (fixed) target. q [M, B], y [B]."""
    return jnp.sum(jnp.mean((q - jax.lax.stop_gradient(y)) ** 2, axis=1))


def policy_loss(alpha: Array, logp: Array, q: Array) -> Array:
    """Line 25: mean over B of (alpha e - min_i Q_i(s, a_m)). logp [B], q [M, B], alpha scalar or [B]."""
    return jnp.mean(alpha * logp - jnp.min(q, axis=0))


def alpha_loss(log_alpha: Array, logp: Array, target_entropy: float) -> Array:
    """SAC v2, eq. 19: mean of -log_alpha (e + target_entropy), e detached; falls when entropy > target."""
    return jnp.mean(-log_alpha * (jax.lax.stop_gradient(logp) + target_entropy))


def polyak(targ: Any, online: Any, tau: float | Array) -> Any:
    """Qtarg <- (1 - tau) Qtarg + tau Q, the paper's polyak rho = 1 - tau; tau = 1 copies exactly."""
    return jax.tree.map(lambda t, o: (1.0 - tau) * t + tau * o, targ, online)


# --- TD3


def td3_target_action(a_next: Array, noise: Array, noise_clip: float) -> Array:
    """Target policy smoothing: clip(mu_targ(s') + clip(noise, -c, c), -1, 1)."""
    return jnp.clip(a_next + jnp.clip(noise, -noise_clip, noise_clip), -1.0, 1.0)


def td3_backup(rew: Array, terminated: Array, q_targ: Array, gamma: float) -> Array:
    """Clipped double-Q: y = r + gamma (1 - d) min_i Qtarg_i(s', a~'). q_targ [M, B]."""
    return rew + gamma * (1.0 - terminated) * jnp.min(q_targ, axis=0)


def td3_policy_loss(q1: Array) -> Array:
    """Deterministic policy gradient through the first critic: -mean Q_1(s, mu(s))."""
    return -jnp.mean(q1)
