"""TD3 (Fujimoto et al. 2018): twin critics with clipped double-Q, target policy smoothing, delayed actor."""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import optax

from dpsac import losses, nets
from dpsac.agents.base import Probe
from dpsac.config import Config
from dpsac.envs import Spaces

Array = jax.Array


class TD3State(NamedTuple):
    actor: nets.MLP  # 1 member
    actor_targ: nets.MLP
    critic: nets.MLP  # 2 members
    critic_targ: nets.MLP
    actor_opt: optax.OptState
    critic_opt: optax.OptState
    key: Array
    step: Array  # critic (gradient) steps taken


class TD3Agent:
    def __init__(self, cfg: Config, spaces: Spaces) -> None:
        self.cfg = cfg
        self.spaces = spaces
        self.k = 1
        self.sparse_metrics = frozenset({"policy_loss"})  # only the delayed steps update the actor
        self.matmul = nets.matmul_dtype(cfg.matmul_dtype)
        self.actor_tx = optax.adam(cfg.actor_lr)
        self.critic_tx = optax.adam(cfg.critic_lr)

    def init(self, key: Array) -> TD3State:
        cfg, sp = self.cfg, self.spaces
        key, k_mu, k_q = jax.random.split(key, 3)
        actor = nets.actor_init(k_mu, 1, sp.obs_dim, sp.act_dim, cfg.hidden)
        critic = nets.critic_init(k_q, 2, sp.obs_dim, sp.act_dim, cfg.hidden)
        return TD3State(
            actor=actor,
            actor_targ=jax.tree.map(jnp.copy, actor),
            critic=critic,
            critic_targ=jax.tree.map(jnp.copy, critic),
            actor_opt=self.actor_tx.init(actor),
            critic_opt=self.critic_tx.init(critic),
            key=key,
            step=jnp.zeros((), jnp.int32),
        )

    def update(self, state: TD3State, batch: dict[str, Array]) -> tuple[TD3State, dict[str, Array]]:
        cfg = self.cfg
        obs, act, rew, next_obs, term = (batch[k] for k in ("obs", "act", "rew", "next_obs", "terminated"))
        key, k_noise = jax.random.split(state.key)

        a_next = nets.deterministic_action(state.actor_targ, next_obs, self.matmul)[0]  # [B, A]
        a_smooth = losses.td3_target_action(
            a_next, cfg.policy_noise * jax.random.normal(k_noise, a_next.shape), cfg.noise_clip
        )
        y = losses.td3_backup(rew, term, nets.q_values(state.critic_targ, next_obs, a_smooth, self.matmul), cfg.gamma)

        def critic_objective(critic: nets.MLP) -> tuple[Array, Array]:
            q = nets.q_values(critic, obs, act, self.matmul)
            return losses.critic_loss(q, y), q

        (c_loss, q), c_grads = jax.value_and_grad(critic_objective, has_aux=True)(state.critic)
        c_updates, critic_opt = self.critic_tx.update(c_grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, c_updates)
        step = state.step + 1

        def delayed(_: None) -> tuple[nets.MLP, nets.MLP, nets.MLP, optax.OptState, Array]:
            # only the first critic drives the actor: slice it out rather than evaluate both
            q1 = jax.tree.map(lambda w: w[:1], critic)

            def actor_objective(actor: nets.MLP) -> Array:
                return losses.td3_policy_loss(
                    nets.q_values(q1, obs, nets.deterministic_action(actor, obs, self.matmul)[0], self.matmul)[0]
                )

            a_loss, a_grads = jax.value_and_grad(actor_objective)(state.actor)
            a_updates, actor_opt = self.actor_tx.update(a_grads, state.actor_opt, state.actor)
            actor = optax.apply_updates(state.actor, a_updates)
            return (
                actor,
                losses.polyak(state.actor_targ, actor, cfg.tau),
                losses.polyak(state.critic_targ, critic, cfg.tau),
                actor_opt,
                a_loss,
            )

        def skip(_: None) -> tuple[nets.MLP, nets.MLP, nets.MLP, optax.OptState, Array]:
            return state.actor, state.actor_targ, state.critic_targ, state.actor_opt, jnp.float32(jnp.nan)

        actor, actor_targ, critic_targ, actor_opt, a_loss = jax.lax.cond(
            step % cfg.policy_delay == 0, delayed, skip, None
        )
        new_state = TD3State(actor, actor_targ, critic, critic_targ, actor_opt, critic_opt, key, step)
        # policy_loss is NaN on the steps without an actor update; the logger averages with nanmean
        return new_state, {"critic_loss": c_loss, "policy_loss": a_loss, "q": jnp.mean(q)}

    def explore(self, policy: nets.MLP, obs: Array, key: Array) -> Array:
        """mu(s) plus Gaussian exploration noise, clipped to the action range. obs [B, D]."""
        a = nets.deterministic_action(policy, obs, self.matmul)[0]
        return jnp.clip(a + self.cfg.exploration_noise * jax.random.normal(key, a.shape), -1.0, 1.0)

    def probe(self, state: TD3State, obs: Array, key: Array) -> Probe:
        """The actor's action without exploration noise (the policy whose value the critics estimate), and the
        critics' estimates of it; TD3 has no density and no temperature, so both are 0. obs [B, D]."""
        a = self.greedy(state.actor, obs)
        zeros = jnp.zeros(obs.shape[:1], jnp.float32)
        return Probe(
            a, zeros, zeros, nets.q_values(state.critic, obs, a, self.matmul), zeros.astype(jnp.int32), zeros[None]
        )

    def greedy(self, policy: nets.MLP, obs: Array) -> Array:
        return nets.deterministic_action(policy, obs, self.matmul)[0]

    def policy_params(self, state: TD3State) -> nets.MLP:
        return state.actor
