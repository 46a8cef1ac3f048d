"""SAC v2 and Dual-Policy SAC: one agent with a policy ensemble of K members (K = 1 is SAC).

Algorithm 1 (docs/specification.md): each of the K policies samples an action, the selection rule picks one member
per transition (or per minibatch), and only the selected action is scored by the critics, acted on, or
trained. With K = 1 the selection always picks member 0 and every line reduces to SAC's.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import optax

from dpsac import losses, nets
from dpsac.agents.base import Probe
from dpsac.config import Config
from dpsac.envs import Spaces

Array = jax.Array


class SACState(NamedTuple):
    policy: nets.MLP  # K members
    critic: nets.MLP  # 2 members
    critic_targ: nets.MLP
    log_alpha: Array  # [1] shared, or [K] with alpha_per_policy
    policy_opt: optax.OptState
    critic_opt: optax.OptState
    alpha_opt: optax.OptState
    key: Array
    step: Array  # gradient steps taken


class SACAgent:
    """Static configuration plus pure functions of ``SACState``."""

    def __init__(self, cfg: Config, spaces: Spaces) -> None:
        assert cfg.n_policies is not None, "resolve the config first"
        self.cfg = cfg
        self.spaces = spaces
        self.k = cfg.n_policies
        self.sparse_metrics: frozenset[str] = frozenset()
        self.matmul = nets.matmul_dtype(cfg.matmul_dtype)
        self.target_entropy = float(-spaces.act_dim if cfg.target_entropy is None else cfg.target_entropy)
        self.policy_tx = optax.adam(cfg.actor_lr)
        self.critic_tx = optax.adam(cfg.critic_lr)
        self.alpha_tx = optax.adam(cfg.alpha_lr)

    def init(self, key: Array) -> SACState:
        cfg, sp = self.cfg, self.spaces
        key, k_pi, k_q = jax.random.split(key, 3)
        policy = nets.policy_init(k_pi, self.k, sp.obs_dim, sp.act_dim, cfg.hidden)
        critic = nets.critic_init(k_q, 2, sp.obs_dim, sp.act_dim, cfg.hidden)
        n_alpha = self.k if cfg.alpha_per_policy else 1
        log_alpha = jnp.full((n_alpha,), np.log(cfg.init_alpha), jnp.float32)
        return SACState(
            policy=policy,
            critic=critic,
            critic_targ=jax.tree.map(jnp.copy, critic),
            log_alpha=log_alpha,
            policy_opt=self.policy_tx.init(policy),
            critic_opt=self.critic_tx.init(critic),
            alpha_opt=self.alpha_tx.init(log_alpha),
            key=key,
            step=jnp.zeros((), jnp.int32),
        )

    def _alpha_of(self, alpha: Array, m: Array) -> Array:
        """The temperature of each transition's selected member: [B] (or the shared scalar)."""
        return alpha[m] if self.cfg.alpha_per_policy else alpha[0]

    def _sample(self, policy: nets.MLP, obs: Array, key: Array, scope: str) -> tuple[Array, Array, Array, Array]:
        """Sample a_k ~ pi_k(.|s) for every member and select. Returns (a_m [B, A], e [B], logp [K, B], m [B])."""
        mean, log_std = nets.policy_dist(policy, obs, self.matmul)  # [K, B, A]
        a, logp = nets.sample_squashed(mean, log_std, jax.random.normal(key, mean.shape), self.cfg.tanh_eps)
        m = losses.select(jax.lax.stop_gradient(logp), self.cfg.select, scope)  # type: ignore[arg-type]
        return losses.gather(a, m), losses.gather(logp, m), logp, m

    def update(self, state: SACState, batch: dict[str, Array]) -> tuple[SACState, dict[str, Array]]:
        """One gradient step of Algorithm 1 (lines 15-29): critics, then policies, temperature, targets."""
        cfg = self.cfg
        obs, act, rew, next_obs, term = (batch[k] for k in ("obs", "act", "rew", "next_obs", "terminated"))
        key, k_next, k_pi = jax.random.split(state.key, 3)
        alpha = jnp.exp(state.log_alpha)

        # Critic target (lines 17-19): the selected next action and its log-prob
        a_next, e_next, _, m_next = self._sample(state.policy, next_obs, k_next, cfg.select_scope)
        q_targ = nets.q_values(state.critic_targ, next_obs, a_next, self.matmul)  # [2, B]
        y = losses.soft_backup(rew, term, q_targ, e_next, self._alpha_of(alpha, m_next), cfg.gamma)

        def critic_objective(critic: nets.MLP) -> tuple[Array, Array]:
            q = nets.q_values(critic, obs, act, self.matmul)
            return losses.critic_loss(q, y), q

        (c_loss, q), c_grads = jax.value_and_grad(critic_objective, has_aux=True)(state.critic)
        c_updates, critic_opt = self.critic_tx.update(c_grads, state.critic_opt, state.critic)
        critic = optax.apply_updates(state.critic, c_updates)

        # Policy step (lines 23-26) against the updated critics, whose weights get no gradient here
        def policy_objective(policy: nets.MLP) -> tuple[Array, tuple[Array, Array, Array]]:
            a_m, e, logp, m = self._sample(policy, obs, k_pi, cfg.select_scope)
            q_pi = nets.q_values(critic, obs, a_m, self.matmul)
            return losses.policy_loss(self._alpha_of(alpha, m), e, q_pi), (e, logp, m)

        (p_loss, (e, logp, m)), p_grads = jax.value_and_grad(policy_objective, has_aux=True)(state.policy)
        p_updates, policy_opt = self.policy_tx.update(p_grads, state.policy_opt, state.policy)
        policy = optax.apply_updates(state.policy, p_updates)

        # Temperature (SAC v2 eq. 19): shared alpha on the selected e; per-policy alpha_k on policy k's own
        # log-probs over the whole minibatch, since alpha_k regulates pi_k's entropy (SPEC A3)
        def temperature_objective(log_alpha: Array) -> Array:
            if cfg.alpha_per_policy:
                return jnp.sum(jax.vmap(losses.alpha_loss, (0, 0, None))(log_alpha, logp, self.target_entropy))
            return losses.alpha_loss(log_alpha[0], e, self.target_entropy)

        a_loss, a_grads = jax.value_and_grad(temperature_objective)(state.log_alpha)
        log_alpha, alpha_opt = state.log_alpha, state.alpha_opt
        if cfg.autotune:
            a_updates, alpha_opt = self.alpha_tx.update(a_grads, state.alpha_opt, state.log_alpha)
            log_alpha = optax.apply_updates(state.log_alpha, a_updates)

        # Targets (line 28), every target_update_interval gradient steps; tau = 0 leaves them as they are
        step = state.step + 1
        tau = jnp.where(step % cfg.target_update_interval == 0, cfg.tau, 0.0)
        critic_targ = losses.polyak(state.critic_targ, critic, tau)

        new_state = SACState(policy, critic, critic_targ, log_alpha, policy_opt, critic_opt, alpha_opt, key, step)
        metrics = {
            "critic_loss": c_loss,
            "policy_loss": p_loss,
            "alpha_loss": a_loss,
            "alpha": jnp.mean(jnp.exp(log_alpha)),
            "q": jnp.mean(q),
            "entropy": -jnp.mean(e),  # one-sample estimate of the selected policy's entropy
            "logp": jnp.mean(logp, axis=1),  # [K]: each member's mean log-prob
            "selected": jnp.mean(jax.nn.one_hot(m, self.k), axis=0),  # [K]: how often each was selected
        }
        return new_state, metrics

    def explore(self, policy: nets.MLP, obs: Array, key: Array) -> Array:
        """Acting during training (lines 6-7): sample every member, execute the selected action. obs [B, D]."""
        return self._sample(policy, obs, key, "sample")[0]

    def probe(self, state: SACState, obs: Array, key: Array) -> Probe:
        """``explore``'s action, its log-prob and temperature, and the critics' estimates of it. obs [B, D]."""
        a, e, logp, m = self._sample(state.policy, obs, key, "sample")
        alpha = jnp.broadcast_to(self._alpha_of(jnp.exp(state.log_alpha), m), e.shape)
        return Probe(a, e, alpha, nets.q_values(state.critic, obs, a, self.matmul), m, logp)

    def greedy(self, policy: nets.MLP, obs: Array) -> Array:
        """Deterministic evaluation action (SPEC A4): each member's tanh(mean), chosen by the rule or fixed."""
        mean, log_std = nets.policy_dist(policy, obs, self.matmul)
        a, logp = nets.mean_action(mean, log_std)
        if self.cfg.eval_policy == "select":
            m = losses.select(logp, self.cfg.select, "sample")
        else:
            m = jnp.full(obs.shape[:1], int(self.cfg.eval_policy) - 1)
        return losses.gather(a, m)

    def policy_params(self, state: SACState) -> nets.MLP:
        return state.policy
