"""The real agents on fake minibatches: DP-SAC's gradient routing, K=1 == SAC, temperatures, targets, TD3."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from dpsac import losses, nets
from dpsac.agents import make_agent, resolve
from dpsac.agents.sac import SACAgent, SACState
from dpsac.agents.td3 import TD3Agent, TD3State
from dpsac.config import Config
from dpsac.envs import Spaces

jax.config.update("jax_platforms", "cpu")

OBS_DIM, ACT_DIM, B = 5, 3, 16
SPACES = Spaces(obs_dim=OBS_DIM, act_dim=ACT_DIM, act_low=(-1.0,) * ACT_DIM, act_high=(1.0,) * ACT_DIM)
Batch = dict[str, jax.Array]
SELECTS = [(rule, scope) for rule in ("min-logp", "max-logp") for scope in ("sample", "batch")]
# Each configuration costs one compile of the update; independent options share one where tests allow:
MAX_LOGP_PER_POLICY_ALPHA: dict[str, Any] = dict(select="max-logp", alpha_per_policy=True)
BATCH_FIXED_ALPHA_EVERY_2: dict[str, Any] = dict(select_scope="batch", autotune=False, target_update_interval=2)


def config(algo: str, **kw: Any) -> Config:
    return resolve(Config(algo=algo, env="Hopper-v5", hidden=(32, 32), batch_size=B, **kw))  # type: ignore[arg-type]


def sac(**kw: Any) -> tuple[SACAgent, Callable[..., tuple[SACState, dict[str, jax.Array]]], SACState]:
    """(agent, jitted update, initial state), built and compiled once per configuration."""
    return _sac(config(kw.pop("algo", "dpsac"), **kw))


@functools.cache
def _sac(cfg: Config) -> tuple[SACAgent, Callable[..., tuple[SACState, dict[str, jax.Array]]], SACState]:
    agent = SACAgent(cfg, SPACES)
    return agent, jax.jit(agent.update), agent.init(jax.random.PRNGKey(0))


@functools.cache
def td3() -> tuple[TD3Agent, Callable[..., tuple[TD3State, dict[str, jax.Array]]], TD3State]:
    agent = TD3Agent(config("td3"), SPACES)
    return agent, jax.jit(agent.update), agent.init(jax.random.PRNGKey(0))


def make_batch(seed: int, n: int = B, terminated_p: float = 0.3) -> Batch:
    rng = np.random.default_rng(seed)
    return {
        "obs": jnp.asarray(rng.normal(size=(n, OBS_DIM)), jnp.float32),
        "act": jnp.asarray(rng.uniform(-1, 1, (n, ACT_DIM)), jnp.float32),
        "rew": jnp.asarray(rng.normal(size=n), jnp.float32),
        "next_obs": jnp.asarray(rng.normal(size=(n, OBS_DIM)), jnp.float32),
        "terminated": jnp.asarray(rng.random(n) < terminated_p, jnp.float32),
    }


def leaves(tree: Any) -> list[np.ndarray]:
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def trees_equal(a: Any, b: Any) -> bool:
    la, lb = leaves(a), leaves(b)
    return len(la) == len(lb) and all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(la, lb, strict=True))


def member(tree: nets.MLP, k: int) -> list[np.ndarray]:
    return [x[k] for x in leaves(tree)]


def all_zero(xs: list[np.ndarray]) -> bool:
    return all(np.all(x == 0.0) for x in xs)


def any_nonzero(xs: list[np.ndarray]) -> bool:
    return any(np.any(x != 0.0) for x in xs)


# --- DP-SAC's policy step: each policy learns only from the transitions where it was selected


@functools.cache
def policy_grads(cfg: Config) -> Callable[[SACState, jax.Array, jax.Array, jax.Array], tuple[nets.MLP, nets.MLP]]:
    """Gradients of the policy objective as SACAgent.update builds it (lines 23-26), jitted once per config:
    (per single transition obs[i:i+1] with key keys[i], stacked on a leading axis; on the whole of obs)."""
    agent = _sac(cfg)[0]

    def objective(policy: nets.MLP, critic: nets.MLP, alpha: jax.Array, obs: jax.Array, key: jax.Array) -> jax.Array:
        a_m, e, _, m = agent._sample(policy, obs, key, cfg.select_scope)
        q_pi = nets.q_values(critic, obs, a_m)
        return losses.policy_loss(agent._alpha_of(alpha, m), e, q_pi)

    def grads(state: SACState, obs: jax.Array, keys: jax.Array, key: jax.Array) -> tuple[nets.MLP, nets.MLP]:
        alpha = jnp.exp(state.log_alpha)
        g = jax.grad(objective)
        single = jax.vmap(lambda o, k: g(state.policy, state.critic, alpha, o[None], k))(obs, keys)
        return single, g(state.policy, state.critic, alpha, obs, key)

    return jax.jit(grads)


GRAD_OBS = make_batch(7)["obs"]
GRAD_KEYS = jax.random.split(jax.random.PRNGKey(100), B)
GRAD_KEY = jax.random.PRNGKey(11)


@functools.partial(jax.jit, static_argnums=(6, 7))
def masked_grad(
    policy: nets.MLP,
    critic: nets.MLP,
    alpha: jax.Array,
    obs: jax.Array,
    key: jax.Array,
    m: jax.Array,
    k: int,
    tanh_eps: float,
) -> nets.MLP:
    """Independent of select/gather: member k's own sample and log-prob, counted only on the transitions where
    k was selected (m == k), averaged over the whole minibatch as the policy loss is."""

    def masked(p: nets.MLP) -> jax.Array:
        mean, log_std = nets.policy_dist(p, obs)
        a, logp = nets.sample_squashed(mean, log_std, jax.random.normal(key, mean.shape), tanh_eps)
        q = nets.q_values(critic, obs, a[k])
        per = alpha * logp[k] - jnp.min(q, axis=0)
        return jnp.sum(jnp.where(m == k, per, 0.0)) / obs.shape[0]

    return jax.grad(masked)(policy)


def selection(agent: SACAgent, policy: nets.MLP, obs: jax.Array, key: jax.Array) -> np.ndarray:
    """The selected member per transition, recomputed from the samples with numpy's argmin/argmax."""
    mean, log_std = nets.policy_dist(policy, obs)
    _, logp = nets.sample_squashed(mean, log_std, jax.random.normal(key, mean.shape), agent.cfg.tanh_eps)
    lp = np.asarray(logp, np.float64)
    score = lp if agent.cfg.select == "min-logp" else -lp
    if agent.cfg.select_scope == "batch":
        return np.full(lp.shape[1], np.argmin(score.mean(axis=1)))
    return np.argmin(score, axis=0)


@pytest.mark.parametrize(("rule", "scope"), SELECTS)
def test_policy_gradient_reaches_only_the_selected_member_one_transition(rule: str, scope: str) -> None:
    agent, _, state = sac(select=rule, select_scope=scope)
    single, _ = policy_grads(agent.cfg)(state, GRAD_OBS, GRAD_KEYS, GRAD_KEY)
    picked = []
    for i in range(B):  # B separate minibatches of one transition each
        obs = GRAD_OBS[i : i + 1]
        m = int(selection(agent, state.policy, obs, GRAD_KEYS[i])[0])
        assert int(agent._sample(state.policy, obs, GRAD_KEYS[i], scope)[3][0]) == m
        g = [x[i] for x in leaves(single)]  # this transition's gradient, [K, ...] per leaf
        assert all_zero([x[1 - m] for x in g]), f"transition {i}: the non-selected policy got a gradient"
        assert any_nonzero([x[m] for x in g]), f"transition {i}: the selected policy got no gradient"
        picked.append(m)
    assert set(picked) == {0, 1}, "both members should be selected by some transition"


@pytest.mark.parametrize(("rule", "scope"), SELECTS)
def test_policy_gradient_of_each_member_is_its_selected_transitions_only(rule: str, scope: str) -> None:
    agent, _, state = sac(select=rule, select_scope=scope)
    obs, key = GRAD_OBS, GRAD_KEY
    m = selection(agent, state.policy, obs, key)
    if scope == "sample":
        assert set(m.tolist()) == {0, 1}, "both members should be selected somewhere for this test to mean much"
    else:
        assert len(set(m.tolist())) == 1
    _, grads = policy_grads(agent.cfg)(state, obs, GRAD_KEYS, key)
    alpha = jnp.exp(state.log_alpha)[0]
    for k in (0, 1):
        g_k = masked_grad(state.policy, state.critic, alpha, obs, key, jnp.asarray(m), k, agent.cfg.tanh_eps)
        assert all_zero(member(g_k, 1 - k))
        if (m == k).any():
            assert any_nonzero(member(grads, k))
            for x, y in zip(member(grads, k), member(g_k, k), strict=True):
                np.testing.assert_allclose(x, y, rtol=1e-4, atol=1e-6)
        else:
            assert all_zero(member(grads, k)), "a member selected nowhere got a gradient"


def test_update_with_batch_scope_leaves_the_unselected_policy_untouched() -> None:
    """One real update: with one member selected for the whole minibatch, Adam moves only that member."""
    agent, update, state = sac(**BATCH_FIXED_ALPHA_EVERY_2)
    assert agent.cfg.select_scope == "batch"
    new, metrics = update(state, make_batch(3))
    sel = np.asarray(metrics["selected"])
    m = int(np.argmax(sel))
    np.testing.assert_array_equal(sel, np.eye(2, dtype=np.float32)[m])
    # the selection the update made is the one the rule gives on its own policy samples
    _, _, k_pi = jax.random.split(state.key, 3)
    assert (selection(agent, state.policy, make_batch(3)["obs"], k_pi) == m).all()
    for old, now in zip(member(state.policy, 1 - m), member(new.policy, 1 - m), strict=True):
        np.testing.assert_array_equal(old, now)
    assert any(not np.array_equal(o, n) for o, n in zip(member(state.policy, m), member(new.policy, m), strict=True))


# --- one whole update against a float64 numpy recomputation of Algorithm 1, lines 15-26


def np_mlp(params: nets.MLP, x: np.ndarray, m: int) -> np.ndarray:
    h = np.asarray(x, np.float64)
    for i, layer in enumerate(params):
        h = h @ np.asarray(layer["w"][m], np.float64) + np.asarray(layer["b"][m], np.float64)
        if i < len(params) - 1:
            h = np.maximum(h, 0.0)
    return h


def np_sample(policy: nets.MLP, obs: np.ndarray, eps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Every member's squashed sample and its log-density: ([K, B, A], [K, B])."""
    out = np.stack([np_mlp(policy, obs, k) for k in range(nets.n_members(policy))])
    mean, log_std = out[..., :ACT_DIM], np.clip(out[..., ACT_DIM:], -20.0, 2.0)
    u = mean + np.exp(log_std) * eps
    gauss = -0.5 * ((u - mean) / np.exp(log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    return np.tanh(u), np.sum(gauss - np.log(1.0 - np.tanh(u) ** 2), axis=-1)


def np_q(critic: nets.MLP, obs: np.ndarray, act: np.ndarray) -> np.ndarray:
    x = np.concatenate([obs, act], axis=1)
    return np.stack([np_mlp(critic, x, i)[:, 0] for i in range(2)])


@pytest.mark.parametrize("rule", ["min-logp", "max-logp"])
def test_update_losses_match_a_numpy_recomputation(rule: str) -> None:
    agent, update, state = sac(**MAX_LOGP_PER_POLICY_ALPHA) if rule == "max-logp" else sac()
    per_policy = agent.cfg.alpha_per_policy
    # targets unlike the critics and unequal temperatures, so that mixing any of them up shows
    other = nets.critic_init(jax.random.PRNGKey(9), 2, OBS_DIM, ACT_DIM, agent.cfg.hidden)
    log_alpha0 = jnp.log(jnp.asarray([0.05, 0.9] if per_policy else [0.5], jnp.float32))
    state = state._replace(critic_targ=other, log_alpha=log_alpha0)
    batch = make_batch(6)
    new, metrics = update(state, batch)
    obs, act, rew, next_obs, term = (
        np.asarray(batch[k], np.float64) for k in ("obs", "act", "rew", "next_obs", "terminated")
    )
    key, k_next, k_pi = jax.random.split(state.key, 3)
    assert np.array_equal(np.asarray(new.key), np.asarray(key))
    pick = np.argmax if rule == "max-logp" else np.argmin
    log_alpha = np.asarray(state.log_alpha, np.float64)
    alpha = np.exp(log_alpha)
    rows = np.arange(B)

    # critic target: each policy samples at s' (noise from k_next), the rule picks m', target critics score it
    eps = np.asarray(jax.random.normal(k_next, (2, B, ACT_DIM)), np.float64)
    a_next, lp_next = np_sample(state.policy, next_obs, eps)
    assert np.min(np.abs(lp_next[0] - lp_next[1])) > 1e-4  # no near-ties for float32 vs float64
    m_next = pick(lp_next, axis=0)
    alpha_next = alpha[m_next] if per_policy else alpha[0]
    q_targ = np_q(state.critic_targ, next_obs, a_next[m_next, rows])
    y = rew + 0.99 * (1.0 - term) * (q_targ.min(axis=0) - alpha_next * lp_next[m_next, rows])
    q = np_q(state.critic, obs, act)
    np.testing.assert_allclose(float(metrics["critic_loss"]), np.sum(np.mean((q - y) ** 2, axis=1)), rtol=1e-4)
    np.testing.assert_allclose(float(metrics["q"]), q.mean(), rtol=1e-4, atol=1e-6)

    # policy loss at s (noise from k_pi), scored by the critics after this step's critic update
    eps = np.asarray(jax.random.normal(k_pi, (2, B, ACT_DIM)), np.float64)
    a_pi, lp = np_sample(state.policy, obs, eps)
    assert np.min(np.abs(lp[0] - lp[1])) > 1e-4
    m = pick(lp, axis=0)
    e = lp[m, rows]
    alpha_m = alpha[m] if per_policy else alpha[0]
    q_pi = np_q(new.critic, obs, a_pi[m, rows])
    expect_policy = np.mean(alpha_m * e - q_pi.min(axis=0))
    np.testing.assert_allclose(float(metrics["policy_loss"]), expect_policy, rtol=1e-4)
    np.testing.assert_allclose(float(metrics["entropy"]), -e.mean(), rtol=1e-4)

    # temperature: shared on the selected e; per policy, alpha_k on policy k's log-probs over the minibatch
    target = -float(ACT_DIM)
    if per_policy:
        expect_alpha = sum(np.mean(-log_alpha[k] * (lp[k] + target)) for k in range(2))
    else:
        expect_alpha = np.mean(-log_alpha[0] * (e + target))
    np.testing.assert_allclose(float(metrics["alpha_loss"]), expect_alpha, rtol=1e-4)


# --- K = 1 DP-SAC is SAC


def test_dpsac_with_one_policy_is_sac_exactly() -> None:
    a1, up1, s1 = sac(algo="dpsac", n_policies=1)
    a2, up2, s2 = sac(algo="sac")
    assert a1.k == a2.k == 1 and nets.n_members(s1.policy) == 1
    assert trees_equal(s1, s2)
    for i in range(5):
        batch = make_batch(20 + i)
        s1, m1 = up1(s1, batch)
        s2, m2 = up2(s2, batch)
        assert m1.keys() == m2.keys()
        for name in m1:
            assert np.array_equal(np.asarray(m1[name]), np.asarray(m2[name])), name
        np.testing.assert_array_equal(np.asarray(m1["selected"]), [1.0])
    assert trees_equal(s1, s2)
    assert not trees_equal(s1.policy, sac(algo="sac")[2].policy)  # they did train
    obs = make_batch(99)["obs"]
    key = jax.random.PRNGKey(5)
    explore1, explore2 = a1.explore(s1.policy, obs, key), a2.explore(s2.policy, obs, key)
    np.testing.assert_array_equal(np.asarray(explore1), np.asarray(explore2))
    np.testing.assert_array_equal(np.asarray(a1.greedy(s1.policy, obs)), np.asarray(a2.greedy(s2.policy, obs)))
    # and SAC acts with its single member: greedy is tanh(mean), explore the one sample
    mean, log_std = nets.policy_dist(s2.policy, obs)
    np.testing.assert_array_equal(np.asarray(a2.greedy(s2.policy, obs)), np.asarray(jnp.tanh(mean[0])))
    a, _ = nets.sample_squashed(mean, log_std, jax.random.normal(key, mean.shape))
    np.testing.assert_array_equal(np.asarray(a2.explore(s2.policy, obs, key)), np.asarray(a[0]))


# --- K = 2 metrics and selection


@pytest.mark.parametrize("rule", ["min-logp", "max-logp"])
def test_two_policies_metrics_and_selection(rule: str) -> None:
    agent, update, state = sac(**MAX_LOGP_PER_POLICY_ALPHA) if rule == "max-logp" else sac()
    assert agent.cfg.select == rule
    batch = make_batch(4)
    new, metrics = update(state, batch)
    assert metrics["logp"].shape == (2,) and metrics["selected"].shape == (2,)
    np.testing.assert_allclose(float(jnp.sum(metrics["selected"])), 1.0, rtol=1e-6)

    # the policy-step samples, recomputed from the update's key split
    _, _, k_pi = jax.random.split(state.key, 3)
    _, e, logp, m = agent._sample(state.policy, batch["obs"], k_pi, "sample")
    lp, m_np = np.asarray(logp), np.asarray(m)
    pick = np.argmax(lp, axis=0) if rule == "max-logp" else np.argmin(lp, axis=0)
    np.testing.assert_array_equal(m_np, pick)
    chosen = lp[m_np, np.arange(B)]
    other = lp[1 - m_np, np.arange(B)]
    assert (chosen >= other).all() if rule == "max-logp" else (chosen <= other).all()
    np.testing.assert_allclose(np.asarray(e), chosen, rtol=1e-6)
    # the metrics report these very samples
    np.testing.assert_allclose(np.asarray(metrics["logp"]), lp.mean(axis=1), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(metrics["selected"]), np.bincount(m_np, minlength=2) / B, rtol=1e-6)
    np.testing.assert_allclose(float(metrics["entropy"]), -chosen.mean(), rtol=1e-5, atol=1e-6)

    # acting: every member samples with the same key, the rule picks per observation
    obs = make_batch(5)["obs"]
    key = jax.random.PRNGKey(8)
    mean, log_std = nets.policy_dist(new.policy, obs)
    a_all, logp_all = nets.sample_squashed(mean, log_std, jax.random.normal(key, mean.shape), agent.cfg.tanh_eps)
    lpa = np.asarray(logp_all)
    k = np.argmax(lpa, axis=0) if rule == "max-logp" else np.argmin(lpa, axis=0)
    assert set(k.tolist()) == {0, 1}
    acted = np.asarray(agent.explore(new.policy, obs, key))
    np.testing.assert_array_equal(acted, np.asarray(a_all)[k, np.arange(B)])
    assert acted.min() >= -1.0 and acted.max() <= 1.0


# --- temperatures


def test_shared_alpha_moves() -> None:
    _, update, state = sac()
    assert state.log_alpha.shape == (1,)
    np.testing.assert_allclose(float(state.log_alpha[0]), math.log(0.2), rtol=1e-6)
    for i in range(3):
        state, metrics = update(state, make_batch(30 + i))
    assert float(state.log_alpha[0]) != np.float32(math.log(0.2))
    np.testing.assert_allclose(float(metrics["alpha"]), math.exp(float(state.log_alpha[0])), rtol=1e-6)


def test_alpha_per_policy_has_one_temperature_per_member_and_both_move() -> None:
    _, update, state = sac(**MAX_LOGP_PER_POLICY_ALPHA)
    init = np.asarray(state.log_alpha)
    assert init.shape == (2,)
    np.testing.assert_allclose(init, [math.log(0.2)] * 2, rtol=1e-6)
    for i in range(3):
        state, metrics = update(state, make_batch(40 + i))
    la = np.asarray(state.log_alpha)
    assert la.shape == (2,)
    assert (la != init).all(), "both temperatures should move"
    np.testing.assert_allclose(float(metrics["alpha"]), np.exp(la).mean(), rtol=1e-6)


def test_autotune_off_keeps_alpha() -> None:
    _, update, state = sac(**BATCH_FIXED_ALPHA_EVERY_2)
    init = np.asarray(state.log_alpha)
    policy0 = state.policy
    for i in range(3):
        state, metrics = update(state, make_batch(50 + i))
        np.testing.assert_array_equal(np.asarray(state.log_alpha), init)
        np.testing.assert_allclose(float(metrics["alpha"]), 0.2, rtol=1e-6)
    assert not trees_equal(state.policy, policy0)  # the rest did train


# --- target critics


def test_target_update_interval() -> None:
    _, update, s0 = sac(**BATCH_FIXED_ALPHA_EVERY_2)
    s1, _ = update(s0, make_batch(60))
    assert not trees_equal(s1.critic, s0.critic)
    assert trees_equal(s1.critic_targ, s0.critic_targ), "targets moved on the first of two steps"
    s2, _ = update(s1, make_batch(61))
    assert not trees_equal(s2.critic_targ, s1.critic_targ), "targets did not move on the second step"
    expect = losses.polyak(s1.critic_targ, s2.critic, 0.005)
    for x, y in zip(leaves(s2.critic_targ), leaves(expect), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
    s3, _ = update(s2, make_batch(62))
    assert trees_equal(s3.critic_targ, s2.critic_targ)
    assert int(s3.step) == 3


def test_default_targets_move_every_step() -> None:
    _, update, s0 = sac()
    s1, _ = update(s0, make_batch(63))
    expect = losses.polyak(s0.critic_targ, s1.critic, 0.005)
    assert not trees_equal(s1.critic_targ, s0.critic_targ)
    for x, y in zip(leaves(s1.critic_targ), leaves(expect), strict=True):
        np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)


def test_terminated_target_does_not_depend_on_next_obs() -> None:
    _, update, state = sac()
    done = {**make_batch(70), "terminated": jnp.ones(B, jnp.float32)}
    moved = {**done, "next_obs": done["next_obs"] * 50.0 + 3.0}
    s_a, m_a = update(state, done)
    s_b, m_b = update(state, moved)
    assert np.array_equal(np.asarray(m_a["critic_loss"]), np.asarray(m_b["critic_loss"]))
    assert trees_equal(s_a.critic, s_b.critic)
    # control: when the transitions bootstrap, next_obs matters
    live = {**done, "terminated": jnp.zeros(B, jnp.float32)}
    s_c, m_c = update(state, live)
    s_d, m_d = update(state, {**live, "next_obs": moved["next_obs"]})
    assert not np.array_equal(np.asarray(m_c["critic_loss"]), np.asarray(m_d["critic_loss"]))
    assert not trees_equal(s_c.critic, s_d.critic)

    _, update3, state3 = td3()
    t_a, n_a = update3(state3, done)
    t_b, n_b = update3(state3, moved)
    assert np.array_equal(np.asarray(n_a["critic_loss"]), np.asarray(n_b["critic_loss"]))
    assert trees_equal(t_a.critic, t_b.critic)


# --- TD3


def test_td3_delayed_actor_and_targets() -> None:
    agent, update, state = td3()
    assert agent.cfg.policy_delay == 2
    for i in range(1, 7):
        new, metrics = update(state, make_batch(80 + i))
        assert not trees_equal(new.critic, state.critic), f"critic did not move at update {i}"
        if i % 2 == 1:
            assert trees_equal(new.actor, state.actor), f"actor moved at update {i}"
            assert trees_equal(new.actor_targ, state.actor_targ)
            assert trees_equal(new.critic_targ, state.critic_targ)
            assert math.isnan(float(metrics["policy_loss"]))
        else:
            assert not trees_equal(new.actor, state.actor), f"actor did not move at update {i}"
            assert not trees_equal(new.actor_targ, state.actor_targ)
            assert not trees_equal(new.critic_targ, state.critic_targ)
            assert math.isfinite(float(metrics["policy_loss"]))
            for x, y in zip(
                leaves(new.actor_targ), leaves(losses.polyak(state.actor_targ, new.actor, 0.005)), strict=True
            ):
                np.testing.assert_allclose(x, y, rtol=1e-6, atol=1e-7)
        assert math.isfinite(float(metrics["critic_loss"]))
        state = new
    assert int(state.step) == 6


def test_td3_losses_match_a_numpy_recomputation() -> None:
    agent, update, state = td3()
    # targets unlike the online networks, so that mixing them up shows
    k_a, k_q = jax.random.split(jax.random.PRNGKey(9))
    state = state._replace(
        actor_targ=nets.actor_init(k_a, 1, OBS_DIM, ACT_DIM, agent.cfg.hidden),
        critic_targ=nets.critic_init(k_q, 2, OBS_DIM, ACT_DIM, agent.cfg.hidden),
    )
    for i in (1, 2):
        batch = make_batch(95 + i)
        new, metrics = update(state, batch)
        obs, act, rew, next_obs, term = (
            np.asarray(batch[k], np.float64) for k in ("obs", "act", "rew", "next_obs", "terminated")
        )
        _, k_noise = jax.random.split(state.key)
        noise = 0.2 * np.asarray(jax.random.normal(k_noise, (B, ACT_DIM)), np.float64)
        a_next = np.clip(np.tanh(np_mlp(state.actor_targ, next_obs, 0)) + np.clip(noise, -0.5, 0.5), -1.0, 1.0)
        y = rew + 0.99 * (1.0 - term) * np_q(state.critic_targ, next_obs, a_next).min(axis=0)
        q = np_q(state.critic, obs, act)
        np.testing.assert_allclose(float(metrics["critic_loss"]), np.sum(np.mean((q - y) ** 2, axis=1)), rtol=1e-4)
        if i == 2:  # the delayed actor step: -mean Q_1(s, mu(s)) under the critic just updated
            q1 = np_q(new.critic, obs, np.tanh(np_mlp(state.actor, obs, 0)))[0]
            np.testing.assert_allclose(float(metrics["policy_loss"]), -q1.mean(), rtol=1e-4)
        state = new


def test_td3_explore_and_greedy() -> None:
    agent, _, state = td3()
    obs = make_batch(90)["obs"]
    key = jax.random.PRNGKey(3)
    mu = nets.deterministic_action(state.actor, obs)[0]
    np.testing.assert_array_equal(np.asarray(agent.greedy(state.actor, obs)), np.asarray(mu))
    a = np.asarray(agent.explore(state.actor, obs, key))
    expect = np.clip(np.asarray(mu) + 0.1 * np.asarray(jax.random.normal(key, mu.shape)), -1.0, 1.0)
    np.testing.assert_allclose(a, expect, rtol=1e-6, atol=1e-7)
    assert a.min() >= -1.0 and a.max() <= 1.0
    # large exploration noise: still inside [-1, 1], and clipped (reaches the bounds)
    noisy = make_agent(config("td3", exploration_noise=5.0), SPACES)
    an = np.asarray(noisy.explore(state.actor, obs, key))
    assert an.min() >= -1.0 and an.max() <= 1.0
    assert (an == 1.0).any() and (an == -1.0).any()


# --- evaluation actions (SPEC A4)


def test_greedy_fixed_member() -> None:
    obs = make_batch(91)["obs"]
    for choice, k in (("1", 0), ("2", 1)):
        agent = SACAgent(config("dpsac", eval_policy=choice), SPACES)
        policy = agent.init(jax.random.PRNGKey(0)).policy
        mean, _ = nets.policy_dist(policy, obs)
        np.testing.assert_array_equal(np.asarray(agent.greedy(policy, obs)), np.asarray(jnp.tanh(mean[k])))
    # the two members do act differently (so the check above can tell them apart)
    assert not np.allclose(np.asarray(jnp.tanh(mean[0])), np.asarray(jnp.tanh(mean[1])))


@pytest.mark.parametrize("rule", ["min-logp", "max-logp"])
def test_greedy_select_uses_the_rule_at_mean_actions(rule: str) -> None:
    agent = SACAgent(config("dpsac", select=rule, eval_policy="select"), SPACES)
    # random members whose mean-action log-densities cross over these observations
    policy = nets.policy_init(jax.random.PRNGKey(3), 2, OBS_DIM, ACT_DIM, agent.cfg.hidden)
    obs = make_batch(92)["obs"]
    mean, log_std = nets.policy_dist(policy, obs)
    mu, ls = np.asarray(mean, np.float64), np.asarray(log_std, np.float64)
    # float64 log-density of each member's own mean action: u = mean
    logp = np.sum(-0.5 * math.log(2 * math.pi) - ls - np.log(1.0 - np.tanh(mu) ** 2), axis=-1)  # [K, B]
    assert np.min(np.abs(logp[0] - logp[1])) > 1e-3  # no near-ties
    k = np.argmax(logp, axis=0) if rule == "max-logp" else np.argmin(logp, axis=0)
    assert set(k.tolist()) == {0, 1}
    tanh_mean = np.asarray(jnp.tanh(mean))
    np.testing.assert_array_equal(np.asarray(agent.greedy(policy, obs)), tanh_mean[k, np.arange(B)])


@pytest.mark.parametrize("algo", ["dpsac", "td3"])
def test_the_fast_path_gives_the_plain_updates_losses(algo: str) -> None:
    """The trainer's path (U updates as one lax.scan, stacked over seeds, donated buffers) against U plain
    calls of the agent's update: the same losses, metric sums and parameters, to float rounding."""
    from dpsac.train.step import over_lanes, scan_updates, update_into_window

    cfg = config(algo)
    agent = make_agent(cfg, SPACES)
    u = 3
    batches = [make_batch(seed) for seed in range(u)]
    state = agent.init(jax.random.PRNGKey(0))
    plain = jax.jit(agent.update)
    plain_metrics = []
    s = state
    for b in batches:
        s, m = plain(s, b)
        plain_metrics.append(m)
    stacked = {k: jnp.stack([b[k] for b in batches])[None] for k in batches[0]}  # [seed, U, B, ...]
    shapes = jax.eval_shape(agent.update, state, batches[0])[1]
    acc = {k: (jnp.zeros((1, *v.shape)), jnp.zeros((1, *v.shape), jnp.int32)) for k, v in shapes.items()}
    fast = jax.jit(over_lanes(scan_updates(update_into_window(agent)), 1), donate_argnums=(0, 2))
    fast_state, fast_acc = fast(jax.tree.map(lambda x: jnp.copy(x)[None], state), stacked, acc)
    for k, (total, count) in fast_acc.items():
        present = [np.asarray(m[k]) for m in plain_metrics if not np.any(np.isnan(np.asarray(m[k])))]
        assert np.all(np.asarray(count[0]) == len(present)), k
        np.testing.assert_allclose(np.asarray(total[0]), np.sum(present, axis=0), rtol=1e-5, atol=1e-6, err_msg=k)
    for want, got in zip(leaves(s), leaves(jax.tree.map(lambda x: x[0], fast_state)), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    # not vacuous: the updates moved the parameters
    assert not trees_equal(state, s)


# --- bfloat16 matmuls (opt-in)


@pytest.mark.parametrize("algo", ["dpsac", "td3"])
def test_bfloat16_matmuls_round_the_update_but_keep_it_float32(algo: str) -> None:
    """matmul_dtype=bfloat16 casts the matmul inputs alone: the state stays float32 and each update's losses agree
    with float32's to bfloat16 rounding (8 bits of mantissa), yet differ, so the cast really happens."""
    cfgs = [config(algo), config(algo, matmul_dtype="bfloat16")]
    agents: list[Any] = [TD3Agent(c, SPACES) if algo == "td3" else SACAgent(c, SPACES) for c in cfgs]
    states = [a.init(jax.random.PRNGKey(0)) for a in agents]
    assert trees_equal(states[0], states[1])
    updates = [jax.jit(a.update) for a in agents]
    for i in range(3):
        batch = make_batch(40 + i)
        pairs = [up(s, batch) for up, s in zip(updates, states, strict=True)]
        states = [p[0] for p in pairs]
        loss32, loss16 = (float(p[1]["critic_loss"]) for p in pairs)
        assert loss16 != loss32 and abs(loss16 - loss32) <= 3e-2 * abs(loss32), (loss32, loss16)
    assert {x.dtype for x in jax.tree.leaves(states[1])} <= {jnp.dtype(jnp.float32), jnp.dtype(jnp.int32),
                                                              jnp.dtype(jnp.uint32)}  # fmt: skip
    obs = make_batch(99)["obs"]
    acts = [np.asarray(a.greedy(a.policy_params(s), obs)) for a, s in zip(agents, states, strict=True)]
    assert acts[1].dtype == np.float32 and 0 < np.max(np.abs(acts[1] - acts[0])) < 5e-2


@pytest.mark.slow  # a stacked and two single bfloat16 updates, each its own compile (about 15 s): CI's slow step
def test_bfloat16_update_stacked_over_seeds_runs_as_each_seed_alone() -> None:
    """A population vmaps the update over seeds, which turns the members' 2-D bfloat16 dots into batched ones:
    they must still run (XLA's CPU runtime lacks some batched bf16 layouts) and give each seed's own update."""
    agent, update, state = sac(algo="dpsac", matmul_dtype="bfloat16")
    other = agent.init(jax.random.PRNGKey(1))
    stacked = jax.tree.map(lambda a, b: jnp.stack([a, b]), state, other)
    batch = make_batch(7)
    both, metrics = jax.jit(jax.vmap(agent.update, in_axes=(0, None)))(stacked, batch)
    for i, s in enumerate((state, other)):
        alone, m = update(s, batch)
        np.testing.assert_allclose(float(metrics["critic_loss"][i]), float(m["critic_loss"]), rtol=1e-5)
        for x, y in zip(jax.tree.leaves(alone.policy), jax.tree.leaves(both.policy), strict=True):
            np.testing.assert_allclose(np.asarray(y)[i], np.asarray(x), atol=1e-6)


# --- golden values: what one seed's first updates compute, pinned across versions

# Two updates (TD3: its first actor update included) from PRNGKey(0) on make_batch(0) then make_batch(1), with
# config()'s 32x32 networks: the second update's metrics (summed over members), and per network the sum of
# |parameters| and a cosine-weighted sum that also sees a permutation. A change to initialisation, key
# splitting, the losses or Adam moves them; a refactor must not. Regenerate only for a change meant to alter
# the numbers, and say so in its commit.
GOLDEN: dict[str, tuple[dict[str, float], dict[str, tuple[float, float]]]] = {
    "sac": (
        {"alpha": 0.19988, "alpha_loss": -7.674579, "critic_loss": 1.353644, "entropy": 1.767595,
         "logp": -1.767595, "policy_loss": -0.484575, "q": 0.177377, "selected": 1.0},
        {"policy": (151.3986, -0.08876), "critic": (298.7583, -0.88526), "critic_targ": (298.7814, -0.90173)},
    ),
    "dpsac": (
        {"alpha": 0.19988, "alpha_loss": -8.365931, "critic_loss": 1.368028, "entropy": 2.197076,
         "logp": -3.737787, "policy_loss": -0.56324, "q": 0.177512, "selected": 1.0},
        {"policy": (307.0024, 0.63207), "critic": (298.7483, -0.88158), "critic_targ": (298.7813, -0.9017)},
    ),
    "td3": (
        {"critic_loss": 1.300684, "policy_loss": -0.203937, "q": 0.175926},
        {"actor": (142.1437, -0.7693), "actor_targ": (142.1516, -0.77788), "critic": (298.7404, -0.91224),
         "critic_targ": (298.7813, -0.90193)},
    ),
}  # fmt: skip
GOLDEN_KEY = [683029726, 1624662641]  # the state's key after two updates: the random stream is pinned too


def fingerprint(tree: Any) -> tuple[float, float]:
    x = np.concatenate([np.asarray(leaf, np.float64).ravel() for leaf in jax.tree.leaves(tree)])
    return float(np.abs(x).sum()), float((x * np.cos(np.arange(x.size))).sum())


@pytest.mark.parametrize("algo", ["sac", "dpsac", "td3"])
def test_the_first_updates_give_the_pinned_numbers(algo: str) -> None:
    agent = make_agent(config(algo), SPACES)
    state = agent.init(jax.random.PRNGKey(0))
    update = jax.jit(agent.update)
    for seed in (0, 1):
        state, metrics = update(state, make_batch(seed))
    want_metrics, want_nets = GOLDEN[algo]
    got = {k: float(np.sum(np.asarray(v, np.float64))) for k, v in metrics.items()}
    assert set(got) == set(want_metrics)
    for k, want in want_metrics.items():
        assert got[k] == pytest.approx(want, rel=1e-4, abs=1e-5), k
    for name, (abs_sum, cos_sum) in want_nets.items():
        got_abs, got_cos = fingerprint(getattr(state, name))
        assert got_abs == pytest.approx(abs_sum, rel=1e-5), name
        assert got_cos == pytest.approx(cos_sum, abs=1e-3), name
    assert np.asarray(state.key).tolist() == GOLDEN_KEY
