"""Ensemble MLPs and the squashed Gaussian policy against independent float64 numpy/scipy references."""

from __future__ import annotations

import itertools
import math

import jax
import jax.numpy as jnp
import numpy as np
from scipy.stats import norm  # type: ignore[import-untyped]

from dpsac import nets

jax.config.update("jax_platforms", "cpu")


# --- float64 references, written without the package's formulas


def ref_squashed_logp(u: np.ndarray, mean: np.ndarray, log_std: np.ndarray) -> np.ndarray:
    """log N(u; mean, std) summed over the last axis minus sum log(1 - tanh(u)^2), all float64, direct."""
    u, mean, std = f64(u), f64(mean), np.exp(f64(log_std))
    gauss = -0.5 * ((u - mean) / std) ** 2 - np.log(std) - 0.5 * math.log(2.0 * math.pi)
    log_det = np.log(1.0 - np.tanh(u) ** 2)  # direct: fine in float64 for |u| <= 10
    return np.sum(gauss - log_det, axis=-1)


def ref_mlp(params: nets.MLP, x: np.ndarray, m: int) -> np.ndarray:
    """Member m's plain forward pass in float64: x @ W[m] + b[m], ReLU between layers."""
    h = f64(x)
    for i, layer in enumerate(params):
        h = h @ f64(layer["w"][m]) + f64(layer["b"][m])
        if i < len(params) - 1:
            h = np.maximum(h, 0.0)
    return h


def f32(x: object) -> np.ndarray:
    return np.asarray(x, np.float32)


def f64(x: object) -> np.ndarray:
    return np.asarray(x, np.float64)


# --- the squashed Gaussian


def test_gaussian_part_of_reference_matches_scipy() -> None:
    rng = np.random.default_rng(0)
    u, mean, log_std = rng.normal(size=(50, 4)) * 3, rng.normal(size=(50, 4)), rng.uniform(-3, 1, (50, 4))
    ours = -0.5 * ((u - mean) / np.exp(log_std)) ** 2 - log_std - 0.5 * math.log(2 * math.pi)
    np.testing.assert_allclose(ours, norm.logpdf(u, loc=mean, scale=np.exp(log_std)), rtol=1e-12, atol=1e-12)


def test_squashed_logp_moderate_u_matches_float64_reference() -> None:
    rng = np.random.default_rng(1)
    shape = (2, 16, 3)  # [K, B, A], the agents' shapes (shared compiled ops)
    mean = f32(rng.uniform(-1.5, 1.5, shape))
    log_std = f32(rng.uniform(-3.0, 0.5, shape))
    eps = f32(np.clip(rng.normal(size=shape), -2.5, 2.5))
    a, logp = nets.sample_squashed(jnp.asarray(mean), jnp.asarray(log_std), jnp.asarray(eps))
    assert a.shape == shape and logp.shape == shape[:2]
    assert a.dtype == jnp.float32 and logp.dtype == jnp.float32

    u = f64(mean) + np.exp(f64(log_std)) * f64(eps)
    assert np.max(np.abs(u)) < 6.0
    np.testing.assert_allclose(np.asarray(a), np.tanh(u), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(np.asarray(logp), ref_squashed_logp(u, mean, log_std), rtol=1e-4, atol=1e-3)

    # squashed_logp on the same u agrees with sample_squashed, and the Gaussian part is scipy's
    logp_u = nets.squashed_logp(jnp.asarray(f32(u)), jnp.asarray(mean), jnp.asarray(log_std))
    np.testing.assert_allclose(np.asarray(logp_u), np.asarray(logp), rtol=1e-5, atol=1e-4)
    gauss = np.sum(norm.logpdf(u, loc=f64(mean), scale=np.exp(f64(log_std))), axis=-1)
    log_det = np.sum(np.log(1.0 - np.tanh(u) ** 2), axis=-1)
    np.testing.assert_allclose(np.asarray(logp), gauss - log_det, rtol=1e-4, atol=1e-3)


def test_squashed_logp_large_u_is_accurate_where_naive_float32_fails() -> None:
    rng = np.random.default_rng(2)
    shape = (2, 16, 3)
    sign = rng.choice([-1.0, 1.0], shape)
    mean = f32(sign * rng.uniform(5.0, 8.5, shape))
    log_std = f32(rng.uniform(-2.0, -0.5, shape))
    eps = f32(rng.uniform(-1.0, 1.0, shape))
    u = f64(mean) + np.exp(f64(log_std)) * f64(eps)
    assert np.min(np.abs(u)) > 4.5 and np.max(np.abs(u)) < 10.0
    assert np.max(np.abs(u)) > 8.0

    _, logp = nets.sample_squashed(jnp.asarray(mean), jnp.asarray(log_std), jnp.asarray(eps))
    ref = ref_squashed_logp(u, mean, log_std)
    assert np.all(np.isfinite(np.asarray(logp)))
    np.testing.assert_allclose(np.asarray(logp), ref, rtol=1e-4, atol=2e-3)

    # the naive float32 log(1 - tanh(u)^2) is far off here (or -inf): this comparison can tell them apart
    u32 = jnp.asarray(f32(u))
    naive = jnp.sum(
        -0.5 * ((u32 - mean) / jnp.exp(log_std)) ** 2
        - log_std
        - 0.5 * math.log(2 * math.pi)
        - jnp.log(1.0 - jnp.tanh(u32) ** 2),
        axis=-1,
    )
    naive_err = np.abs(np.asarray(naive, np.float64) - ref)
    assert np.max(np.nan_to_num(naive_err, nan=np.inf)) > 0.1

    # and the gradient through the sample stays finite
    def f(m: jax.Array) -> jax.Array:
        return jnp.sum(nets.sample_squashed(m, jnp.asarray(log_std), jnp.asarray(eps))[1])

    assert np.all(np.isfinite(np.asarray(jax.grad(f)(jnp.asarray(mean)))))


def test_squashed_logp_single_points_by_hand() -> None:
    # u = mean = 0, log_std = 0: log N(0; 0, 1) - log(1) = -0.5 log(2 pi) per dim
    logp = nets.squashed_logp(jnp.zeros((1, 2)), jnp.zeros((1, 2)), jnp.zeros((1, 2)))
    np.testing.assert_allclose(np.asarray(logp), [-math.log(2 * math.pi)], rtol=1e-6)
    # u = 8, mean = 8, log_std = log 0.5 (1 dim): -0.5 log(2 pi) - log 0.5 - log(1 - tanh(8)^2)
    expect = -0.5 * math.log(2 * math.pi) - math.log(0.5) - math.log(1 - math.tanh(8.0) ** 2)
    logp = nets.squashed_logp(jnp.full((1, 1), 8.0), jnp.full((1, 1), 8.0), jnp.full((1, 1), math.log(0.5)))
    np.testing.assert_allclose(np.asarray(logp), [expect], rtol=1e-5)


def test_mean_action_is_tanh_mean_and_its_logp() -> None:
    rng = np.random.default_rng(3)
    shape = (2, 16, 3)
    mean = f32(rng.uniform(-6, 6, shape))
    log_std = f32(rng.uniform(-4, 1, shape))
    a, logp = nets.mean_action(jnp.asarray(mean), jnp.asarray(log_std))
    np.testing.assert_allclose(np.asarray(a), np.tanh(f64(mean)), rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(np.asarray(logp), ref_squashed_logp(mean, mean, log_std), rtol=1e-4, atol=1e-3)
    # equal to a sample with eps = 0
    a0, logp0 = nets.sample_squashed(jnp.asarray(mean), jnp.asarray(log_std), jnp.zeros(shape))
    np.testing.assert_array_equal(np.asarray(a0), np.asarray(a))
    np.testing.assert_allclose(np.asarray(logp0), np.asarray(logp), rtol=1e-6)


# --- ensemble MLPs


def test_mlp_member_outputs_equal_per_member_numpy_forward() -> None:
    rng = np.random.default_rng(4)
    sizes = [5, 7, 6, 3]
    # three members with numpy-drawn weights (no jax.random: an independent source of parameters)
    params: nets.MLP = [
        {"w": jnp.asarray(f32(rng.normal(size=(3, i, o)))), "b": jnp.asarray(f32(rng.normal(size=(3, o))))}
        for i, o in itertools.pairwise(sizes)
    ]
    assert nets.n_members(params) == 3

    # shared input [B, in]
    x = f32(rng.normal(size=(16, 5)))
    out = np.asarray(nets.mlp(params, jnp.asarray(x)))
    assert out.shape == (3, 16, 3)
    for m in range(3):
        np.testing.assert_allclose(out[m], ref_mlp(params, x, m), rtol=1e-5, atol=1e-5)

    # per-member input [M, B, in]: member m sees only x[m]
    xm = f32(rng.normal(size=(3, 16, 5)))
    out = np.asarray(nets.mlp(params, jnp.asarray(xm)))
    assert out.shape == (3, 16, 3)
    for m in range(3):
        np.testing.assert_allclose(out[m], ref_mlp(params, xm[m], m), rtol=1e-5, atol=1e-5)
    # the same input per member gives the shared-input result
    same = np.asarray(nets.mlp(params, jnp.asarray(np.broadcast_to(x, (3, 16, 5)))))
    np.testing.assert_allclose(same, np.asarray(nets.mlp(params, jnp.asarray(x))), rtol=1e-6, atol=1e-6)
    # the ReLU is active somewhere (else the reference would not test it)
    pre = f64(x) @ f64(params[0]["w"][0]) + f64(params[0]["b"][0])
    assert (pre < 0).any() and (pre > 0).any()


def test_init_mlp_bounds_and_independent_members() -> None:
    # the agents' policy shapes (obs 5, hidden 32 x 32, 2 x act 3): fan-ins 5 and 32
    sizes = [5, 32, 32, 6]
    params = nets.init_mlp(jax.random.PRNGKey(1), 2, sizes)
    assert [layer["w"].shape for layer in params] == [(2, 5, 32), (2, 32, 32), (2, 32, 6)]
    assert [layer["b"].shape for layer in params] == [(2, 32), (2, 32), (2, 6)]
    for layer, fan_in in zip(params, sizes[:-1], strict=True):
        bound = 1.0 / math.sqrt(fan_in)
        w, b = np.asarray(layer["w"]), np.asarray(layer["b"])
        for v in (w, b):
            assert v.dtype == np.float32
            assert np.max(np.abs(v)) <= bound
            assert not np.any(v[0] == v[1])  # every member has its own draw
        both = np.concatenate([w.ravel(), b.ravel()])
        # uniform over the whole interval: reaches near both ends, mean 0, std bound / sqrt(3)
        assert both.max() > 0.9 * bound and both.min() < -0.9 * bound
        n = both.size
        assert abs(both.mean()) < 4.0 * bound / math.sqrt(3.0 * n)  # 4 standard errors
        np.testing.assert_allclose(both.std(), bound / math.sqrt(3.0), rtol=4.0 * 0.5 * math.sqrt(0.8 / n))
    # (a wrong bound, say 1/fan_in or 1/sqrt(fan_out), fails the near-both-ends check of the first layer)


def test_network_shapes() -> None:
    key = jax.random.PRNGKey(2)
    pol = nets.policy_init(key, 2, 5, 3, (32, 32))
    assert [layer["w"].shape for layer in pol] == [(2, 5, 32), (2, 32, 32), (2, 32, 6)]
    q = nets.critic_init(key, 2, 5, 3, (32, 32))
    assert [layer["w"].shape for layer in q] == [(2, 8, 32), (2, 32, 32), (2, 32, 1)]
    obs, act = jnp.ones((4, 5)), jnp.zeros((4, 3))
    qv = nets.q_values(q, obs, act)
    assert qv.shape == (2, 4)
    for m in range(2):
        np.testing.assert_allclose(
            np.asarray(qv[m]),
            ref_mlp(q, np.concatenate([np.ones((4, 5)), np.zeros((4, 3))], 1), m)[:, 0],
            rtol=1e-5,
            atol=1e-6,
        )
    actor = nets.actor_init(key, 1, 5, 3, (32, 32))
    a = nets.deterministic_action(actor, obs)
    assert a.shape == (1, 4, 3)
    np.testing.assert_allclose(np.asarray(a), np.tanh(ref_mlp(actor, np.ones((4, 5)), 0))[None], rtol=1e-5, atol=1e-6)


# --- log_std clipping


def test_policy_dist_clips_log_std() -> None:
    obs_dim, act_dim = 5, 3
    params = nets.policy_init(jax.random.PRNGKey(3), 2, obs_dim, act_dim, (32, 32))
    # zero the last layer and set its bias: mean = (0.5, -0.5, 3), log_std = (50, -50, -19.5) for member 0,
    # log_std = (1.5, 2.5, -20.5) for member 1
    bias = np.zeros((2, 2 * act_dim), np.float32)
    bias[:, :act_dim] = [0.5, -0.5, 3.0]
    bias[0, act_dim:] = [50.0, -50.0, -19.5]
    bias[1, act_dim:] = [1.5, 2.5, -20.5]
    last = {"w": jnp.zeros_like(params[-1]["w"]), "b": jnp.asarray(bias)}
    params = [*params[:-1], last]
    mean, log_std = nets.policy_dist(params, jnp.ones((5, obs_dim)))
    assert mean.shape == log_std.shape == (2, 5, act_dim)
    np.testing.assert_array_equal(np.asarray(mean), np.broadcast_to(bias[:, None, :act_dim], (2, 5, act_dim)))
    expect = np.array(
        [[nets.LOG_STD_MAX, nets.LOG_STD_MIN, -19.5], [1.5, nets.LOG_STD_MAX, nets.LOG_STD_MIN]], np.float32
    )
    np.testing.assert_array_equal(np.asarray(log_std), np.broadcast_to(expect[:, None], (2, 5, act_dim)))
    assert (nets.LOG_STD_MIN, nets.LOG_STD_MAX) == (-20.0, 2.0)
    # random networks with large inputs stay in bounds too
    big = nets.policy_init(jax.random.PRNGKey(4), 2, obs_dim, act_dim, (32, 32))
    _, ls = nets.policy_dist(big, jnp.asarray(np.random.default_rng(5).normal(size=(16, obs_dim)) * 1e3, jnp.float32))
    ls_np = np.asarray(ls)
    assert ls_np.min() >= nets.LOG_STD_MIN and ls_np.max() <= nets.LOG_STD_MAX
    assert (ls_np == nets.LOG_STD_MAX).any() or (ls_np == nets.LOG_STD_MIN).any()


def test_tanh_eps_is_sb3s_correction_and_caps_a_saturated_action() -> None:
    """tanh_eps > 0: log(1 - a^2 + eps) from the float32 action, as SB3 and CleanRL compute it; equal to the exact
    form where the action is far from the bounds, capped at log(eps) per dimension where it saturates."""
    mean = jnp.array([[[0.3, -1.2, 10.0]]])
    log_std = jnp.full((1, 1, 3), -1.0)
    eps = jnp.array([[[0.5, -0.2, 0.1]]])
    a, exact = nets.sample_squashed(mean, log_std, eps)
    a_sb3, capped = nets.sample_squashed(mean, log_std, eps, tanh_eps=1e-6)
    np.testing.assert_array_equal(np.asarray(a), np.asarray(a_sb3))
    u = np.asarray(mean + jnp.exp(log_std) * eps, np.float64)[0, 0]
    gauss = -0.5 * (np.asarray(eps, np.float64)[0, 0] ** 2 + math.log(2 * math.pi)) + 1.0
    sb3 = np.sum(gauss - np.log(1 - np.asarray(a, np.float32)[0, 0].astype(np.float64) ** 2 + 1e-6))
    np.testing.assert_allclose(float(capped[0, 0]), sb3, rtol=1e-5)
    # the third dimension saturates (u ~ 10): exact charges 2|u| - 2 log 2 ~ 18.6 nats there, SB3 log(1e-6) ~ 13.8
    np.testing.assert_allclose(
        float(exact[0, 0] - capped[0, 0]), 2 * u[2] - 2 * math.log(2) + math.log(1e-6), rtol=1e-3
    )
    # far from the bounds the two agree to eps's relative size
    mean_small = mean.at[..., 2].set(0.0)
    _, e1 = nets.sample_squashed(mean_small, log_std, eps)
    _, e2 = nets.sample_squashed(mean_small, log_std, eps, tanh_eps=1e-6)
    assert abs(float(e1[0, 0] - e2[0, 0])) < 1e-5
