"""One update of dpsac's SAC and TD3 against Stable-Baselines3's, from the same state, to float32 rounding.

The same initial weights (ours, copied into SB3's modules), the same minibatch (SB3's replay buffer's
``sample`` returns it) and the same Gaussian noise (ours, drawn from our update's keys as the update draws
it) go through SB3's ``train()`` and our ``update``. The noise enters SB3 through the narrowest seam: for
the duration of its ``train()`` call, ``torch.distributions.Normal.rsample`` (SAC's only draw: first the
actions at s, then at s') and ``torch.Tensor.normal_`` (TD3's target smoothing noise) return the given
noise instead of drawing. Compared: the losses, each optimiser's first moment (Adam's exp_avg / mu, which
after one step is (1 - beta1) times the gradient: the gradients themselves, as each optimiser received
them) and every updated parameter, the targets included.

One formula difference is known and accounted for, not hidden (docs/parity.md):
- SB3's SAC critic loss has a factor 0.5: its loss and critic gradients are half of ours. Adam is invariant
  to that scale except through its epsilon, so SB3's critic optimiser gets epsilon / 2 here, which makes its
  step exactly ours (m / (sqrt(v) + eps) with g/2 and eps/2 equals it with g and eps).
SB3's tanh correction, log(1 - tanh(u)^2 + 1e-6), is dpsac's default too (Config.tanh_eps); with
``tanh_eps=0`` (the exact form) the two would differ by about 1e-6 relative where |u| is small, as here.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import jax
import jax.numpy as jnp
import numpy as np
import pytest
import torch as th
from stable_baselines3.common.logger import Logger
from stable_baselines3.common.type_aliases import ReplayBufferSamples

from dpsac import Config, load_policy, runs, train
from dpsac.agents import make_agent, resolve
from dpsac.envs import make_env
from dpsac.peers.sb3_model import policy_layers, sb3_model
from dpsac.train import DivergenceError, episode_seed

B = 64  # minibatch
HIDDEN = (64, 64)


def _linears(module: Any) -> list[Any]:
    return [m for m in module.modules() if isinstance(m, th.nn.Linear)]


def _set(linear: Any, w: np.ndarray, b: np.ndarray) -> None:
    """Our layer (w [in, out], b [out]) into a torch Linear (weight [out, in])."""
    with th.no_grad():
        linear.weight.copy_(th.from_numpy(np.array(w.T)))
        linear.bias.copy_(th.from_numpy(np.array(b)))


def _load_mlp(linears: list[Any], mlp: Any, member: int) -> None:
    assert len(linears) == len(mlp)
    for lin, layer in zip(linears, mlp, strict=True):
        _set(lin, np.asarray(layer["w"][member]), np.asarray(layer["b"][member]))


def _load_critic(critic: Any, ours: Any) -> None:
    for i, q in enumerate(critic.q_networks):  # q_networks[0] is Q_1: TD3's actor is trained through it
        _load_mlp(_linears(q), ours, i)


def _mlp_of(linears: list[Any]) -> list[tuple[np.ndarray, np.ndarray]]:
    return [(lin.weight.detach().numpy().T, lin.bias.detach().numpy()) for lin in linears]


def _assert_mlp(theirs: list[tuple[np.ndarray, np.ndarray]], ours: Any, member: int, what: str, atol: float) -> None:
    for n, ((w, b), layer) in enumerate(zip(theirs, ours, strict=True)):
        np.testing.assert_allclose(np.asarray(layer["w"][member]), w, rtol=0, atol=atol, err_msg=f"{what} layer {n} w")
        np.testing.assert_allclose(np.asarray(layer["b"][member]), b, rtol=0, atol=atol, err_msg=f"{what} layer {n} b")


def _assert_close_rel(ours: np.ndarray, theirs: np.ndarray, what: str, rel: float = 1e-4) -> None:
    """Equal up to ``rel`` of the array's largest entry (float32 sums in another order)."""
    scale = float(np.max(np.abs(theirs)))
    assert scale > 0, f"{what} is all zero: nothing was compared"
    err = float(np.max(np.abs(ours - theirs)))
    assert err <= rel * scale, f"{what}: max difference {err:.3g} against a scale of {scale:.3g}"


def _adam_mu(opt_state: Any) -> Any:
    """optax.adam's first moment (its ScaleByAdamState.mu) in our parameters' tree."""
    (adam, *_) = opt_state
    return adam.mu


def _torch_moments(optimizer: Any, linears: list[Any]) -> list[tuple[np.ndarray, np.ndarray]]:
    state = optimizer.state
    return [(state[lin.weight]["exp_avg"].numpy().T, state[lin.bias]["exp_avg"].numpy()) for lin in linears]


@contextlib.contextmanager
def _given_noise(rsample: list[np.ndarray] = (), normal_: list[np.ndarray] = ()) -> Iterator[None]:  # type: ignore[assignment]
    """SB3's draws replaced by the given standard-normal noise, in call order; every one must be used."""
    rs, nm = list(rsample), list(normal_)

    def fake_rsample(self: Any, sample_shape: Any = ()) -> Any:
        eps = th.from_numpy(np.array(rs.pop(0)))
        assert eps.shape == self.loc.shape
        return self.loc + self.scale * eps

    def fake_normal_(self: Any, mean: float = 0.0, std: float = 1.0, **_: Any) -> Any:
        eps = th.from_numpy(np.array(nm.pop(0)))
        assert eps.shape == self.shape
        with th.no_grad():
            return self.copy_(mean + std * eps)

    mp = pytest.MonkeyPatch()
    mp.setattr(th.distributions.Normal, "rsample", fake_rsample)
    mp.setattr(th.Tensor, "normal_", fake_normal_)
    try:
        yield
    finally:
        mp.undo()
    assert not rs and not nm, "SB3 drew fewer samples than it was given"


def _batch(obs_dim: int, act_dim: int, seed: int) -> dict[str, np.ndarray]:
    rng = np.random.default_rng(seed)
    return {
        "obs": rng.normal(size=(B, obs_dim)).astype(np.float32),
        "act": rng.uniform(-1, 1, size=(B, act_dim)).astype(np.float32),
        "rew": rng.normal(size=B).astype(np.float32),
        "next_obs": rng.normal(size=(B, obs_dim)).astype(np.float32),
        "terminated": (rng.uniform(size=B) < 0.2).astype(np.float32),  # some transitions do not bootstrap
    }


def _feed(model: Any, batches: list[dict[str, np.ndarray]]) -> None:
    """SB3's replay buffer hands out these minibatches, in order."""
    queue = list(batches)

    def sample(batch_size: int, env: Any = None) -> ReplayBufferSamples:
        b = queue.pop(0)
        assert batch_size == len(b["rew"])
        t = {k: th.from_numpy(v) for k, v in b.items()}
        return ReplayBufferSamples(t["obs"], t["act"], t["next_obs"], t["terminated"][:, None], t["rew"][:, None])

    model.replay_buffer.sample = sample
    model.set_logger(Logger(folder=None, output_formats=[]))


def _setup(algo: str) -> tuple[Config, Any, Any, Any, Any]:
    th.manual_seed(0)
    cfg = resolve(Config(algo=algo, impl="sb3", env="Hopper-v5", hidden=HIDDEN, batch_size=B))  # type: ignore[arg-type]
    env, spaces = make_env(cfg.env, 0)
    ours_cfg = cfg.replace(impl="dpsac")
    agent = make_agent(ours_cfg, spaces)
    state = agent.init(jax.random.PRNGKey(3))
    model = sb3_model(cfg, env)
    return cfg, spaces, agent, state, model


def _sac_pair() -> tuple[Config, Any, Any, Any, Any]:
    """Our SAC and SB3's from the same weights; SB3's critic Adam eps halved (module docstring)."""
    cfg, sp, agent, state, model = _setup("sac")
    a = sp.act_dim
    pol = state.policy
    _load_mlp(_linears(model.actor.latent_pi), pol[:-1], 0)
    w, b = np.asarray(pol[-1]["w"][0]), np.asarray(pol[-1]["b"][0])  # one head [mean | log_std]
    _set(model.actor.mu, w[:, :a], b[:a])
    _set(model.actor.log_std, w[:, a:], b[a:])
    _load_critic(model.critic, state.critic)
    _load_critic(model.critic_target, state.critic_targ)
    assert abs(float(model.log_ent_coef.detach()) - float(state.log_alpha[0])) < 1e-7  # the same initial alpha, 0.2
    model.critic.optimizer.param_groups[0]["eps"] /= 2  # SB3's factor 0.5 on the critic loss
    return cfg, sp, agent, state, model


def _sac_updates(agent: Any, state: Any, model: Any, batches: list[dict[str, np.ndarray]]) -> tuple[Any, Any, Any]:
    """The same updates through both: (our last state, our last metrics, SB3's last logged values)."""
    update = jax.jit(agent.update)
    _feed(model, batches)
    metrics: Any = None
    for batch in batches:
        a = batch["act"].shape[1]
        # our update's draws, as it makes them: split(key, 3) -> (carry, next actions at s', actions at s)
        _, k_next, k_pi = jax.random.split(state.key, 3)
        eps_next = np.asarray(jax.random.normal(k_next, (1, B, a)))[0]
        eps_pi = np.asarray(jax.random.normal(k_pi, (1, B, a)))[0]
        state, metrics = update(state, {k: jnp.asarray(v) for k, v in batch.items()})
        with _given_noise(rsample=[eps_pi, eps_next]):  # SB3 samples at s first, then at s'
            model.train(gradient_steps=1, batch_size=B)
    return state, metrics, model.logger.name_to_value


def _assert_sac_params(model: Any, new: Any, atol: float) -> None:
    for i, q in enumerate(model.critic.q_networks):
        _assert_mlp(_mlp_of(_linears(q)), new.critic, i, f"critic {i}", atol)
        _assert_mlp(_mlp_of(_linears(model.critic_target.q_networks[i])), new.critic_targ, i, f"target {i}", atol)
    _assert_mlp(_mlp_of(_linears(model.actor.latent_pi)), new.policy[:-1], 0, "policy", atol)
    (hw, hb), (sw, sb) = _mlp_of([model.actor.mu, model.actor.log_std])
    np.testing.assert_allclose(np.asarray(new.policy[-1]["w"][0]), np.concatenate([hw, sw], axis=1), atol=atol)
    np.testing.assert_allclose(np.asarray(new.policy[-1]["b"][0]), np.concatenate([hb, sb]), atol=atol)
    np.testing.assert_allclose(float(new.log_alpha[0]), float(model.log_ent_coef.detach()), atol=atol / 10)


def test_sac_one_update_matches_stable_baselines3() -> None:
    cfg, sp, agent, state, model = _sac_pair()
    new, metrics, logged = _sac_updates(agent, state, model, [_batch(sp.obs_dim, sp.act_dim, seed=1)])

    np.testing.assert_allclose(float(metrics["critic_loss"]), 2 * logged["train/critic_loss"], rtol=1e-5)
    np.testing.assert_allclose(float(metrics["policy_loss"]), logged["train/actor_loss"], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(float(metrics["alpha_loss"]), logged["train/ent_coef_loss"], rtol=1e-4, atol=1e-5)

    # the gradients each optimiser received, as (1 - beta1) g: the critic's are twice SB3's
    critic_lin = [_linears(q) for q in model.critic.q_networks]
    for i, lins in enumerate(critic_lin):
        for n, ((mw, mb), layer) in enumerate(
            zip(_torch_moments(model.critic.optimizer, lins), _adam_mu(new.critic_opt), strict=True)
        ):
            _assert_close_rel(np.asarray(layer["w"][i]), 2 * mw, f"critic {i} layer {n} gradient (w)")
            _assert_close_rel(np.asarray(layer["b"][i]), 2 * mb, f"critic {i} layer {n} gradient (b)")
    actor_lin = [*_linears(model.actor.latent_pi)]
    mu = _adam_mu(new.policy_opt)
    for n, ((mw, mb), layer) in enumerate(zip(_torch_moments(model.actor.optimizer, actor_lin), mu[:-1], strict=True)):
        _assert_close_rel(np.asarray(layer["w"][0]), mw, f"policy layer {n} gradient (w)")
        _assert_close_rel(np.asarray(layer["b"][0]), mb, f"policy layer {n} gradient (b)")
    (hw, hb), (sw, sb) = _torch_moments(model.actor.optimizer, [model.actor.mu, model.actor.log_std])
    _assert_close_rel(np.asarray(mu[-1]["w"][0]), np.concatenate([hw, sw], axis=1), "policy head gradient (w)")
    _assert_close_rel(np.asarray(mu[-1]["b"][0]), np.concatenate([hb, sb]), "policy head gradient (b)")
    alpha_mu = model.ent_coef_optimizer.state[model.log_ent_coef]["exp_avg"].numpy()
    _assert_close_rel(np.asarray(_adam_mu(new.alpha_opt)), alpha_mu, "temperature gradient")

    # every updated parameter; Adam's first step moves each by about lr, so 1e-6 is 0.3% of a step
    moved = float(np.max(np.abs(np.asarray(new.critic[0]["w"]) - np.asarray(state.critic[0]["w"]))))
    assert moved > 0.5 * cfg.critic_lr, "the update did not move the critic: nothing was compared"
    _assert_sac_params(model, new, atol=1e-6)


def test_sac_updates_stay_together_over_several_steps() -> None:
    """Adam's bias correction past its first step, the moving temperature and targets: five updates in a row."""
    cfg, sp, agent, state, model = _sac_pair()
    batches = [_batch(sp.obs_dim, sp.act_dim, seed=s) for s in range(10, 15)]
    new, metrics, logged = _sac_updates(agent, state, model, batches)
    np.testing.assert_allclose(float(metrics["critic_loss"]), 2 * logged["train/critic_loss"], rtol=1e-4)
    np.testing.assert_allclose(float(metrics["policy_loss"]), logged["train/actor_loss"], rtol=1e-4, atol=1e-5)
    assert float(new.log_alpha[0]) < float(state.log_alpha[0]) - 4 * cfg.alpha_lr  # alpha moved, in 5 steps
    # Adam amplifies float32 rounding where a gradient is near 0 (its step is g / (|g| + eps)): over 5 steps a
    # handful of weights may part by a few percent of a step; all the others stay within 1e-6
    ours = [np.asarray(x) for x in jax.tree.leaves((new.critic, new.critic_targ, new.policy))]
    theirs = [np.asarray(x) for x in jax.tree.leaves((_torch_tree(model, "critic"), _torch_tree(model, "critic_target"),
                                                       policy_layers(model)))]  # fmt: skip
    diffs = np.concatenate([np.abs(o - t).ravel() for o, t in zip(ours, theirs, strict=True)])
    assert diffs.max() < 0.1 * cfg.actor_lr, f"a weight parted by {diffs.max():.2g}"
    assert np.mean(diffs > 1e-6) < 1e-3, f"{np.mean(diffs > 1e-6):.2%} of the weights parted by more than 1e-6"
    np.testing.assert_allclose(float(new.log_alpha[0]), float(model.log_ent_coef.detach()), atol=1e-6)


def _torch_tree(model: Any, which: str) -> list[dict[str, np.ndarray]]:
    """SB3's critic (or target) in our layout: [{"w": [2, in, out], "b": [2, out]}, ...]."""
    nets = [_mlp_of(_linears(q)) for q in getattr(model, which).q_networks]
    return [
        {"w": np.stack([n[i][0] for n in nets]), "b": np.stack([n[i][1] for n in nets])} for i in range(len(nets[0]))
    ]


def test_td3_two_updates_match_stable_baselines3() -> None:
    """Two updates: the first trains the critics alone, the second (policy_delay = 2) the actor and targets too."""
    cfg, sp, agent, state, model = _setup("td3")
    a = sp.act_dim
    for lins, ours in ((_linears(model.actor.mu), state.actor), (_linears(model.actor_target.mu), state.actor_targ)):
        _load_mlp(lins, ours, 0)
    _load_critic(model.critic, state.critic)
    _load_critic(model.critic_target, state.critic_targ)

    batches = [_batch(sp.obs_dim, a, seed=s) for s in (1, 2)]
    update = jax.jit(agent.update)
    noises, all_metrics, s = [], [], state
    for batch in batches:
        _, k_noise = jax.random.split(s.key)  # our update's draw: split(key) -> (carry, smoothing noise)
        noises.append(np.asarray(jax.random.normal(k_noise, (B, a))))
        s, m = update(s, {k: jnp.asarray(v) for k, v in batch.items()})
        all_metrics.append(m)
    _feed(model, batches)
    critic_losses, actor_losses = [], []
    for noise in noises:  # one train() call per update, to read each update's losses
        with _given_noise(normal_=[noise]):
            model.train(gradient_steps=1, batch_size=B)
        critic_losses.append(model.logger.name_to_value["train/critic_loss"])
        actor_losses.append(model.logger.name_to_value.get("train/actor_loss"))
        model.logger.name_to_value.clear()

    for m, c in zip(all_metrics, critic_losses, strict=True):
        np.testing.assert_allclose(float(m["critic_loss"]), c, rtol=1e-5)
    assert np.isnan(float(all_metrics[0]["policy_loss"])) and actor_losses[0] is None  # no actor step at first
    np.testing.assert_allclose(float(all_metrics[1]["policy_loss"]), actor_losses[1], rtol=1e-5)

    critic_lin = [_linears(q) for q in model.critic.q_networks]
    for i, lins in enumerate(critic_lin):
        for n, ((mw, mb), layer) in enumerate(
            zip(_torch_moments(model.critic.optimizer, lins), _adam_mu(s.critic_opt), strict=True)
        ):
            _assert_close_rel(np.asarray(layer["w"][i]), mw, f"critic {i} layer {n} first moment (w)")
            _assert_close_rel(np.asarray(layer["b"][i]), mb, f"critic {i} layer {n} first moment (b)")
    actor_lin = _linears(model.actor.mu)
    for n, ((mw, mb), layer) in enumerate(
        zip(_torch_moments(model.actor.optimizer, actor_lin), _adam_mu(s.actor_opt), strict=True)
    ):
        _assert_close_rel(np.asarray(layer["w"][0]), mw, f"actor layer {n} gradient (w)")
        _assert_close_rel(np.asarray(layer["b"][0]), mb, f"actor layer {n} gradient (b)")

    atol = 2e-6  # two Adam steps
    moved = float(np.max(np.abs(np.asarray(s.actor[0]["w"]) - np.asarray(state.actor[0]["w"]))))
    assert moved > 0.5 * cfg.actor_lr, "the actor did not move: nothing was compared"
    assert not np.allclose(np.asarray(s.critic_targ[0]["w"]), np.asarray(state.critic_targ[0]["w"]))
    for i, lins in enumerate(critic_lin):
        _assert_mlp(_mlp_of(lins), s.critic, i, f"critic {i}", atol)
        _assert_mlp(_mlp_of(_linears(model.critic_target.q_networks[i])), s.critic_targ, i, f"target {i}", atol)
    _assert_mlp(_mlp_of(actor_lin), s.actor, 0, "actor", atol)
    _assert_mlp(_mlp_of(_linears(model.actor_target.mu)), s.actor_targ, 0, "actor target", atol)


# --- the loop around the update, against SB3's (docs/parity.md, "the audit")


def test_settings_map_one_to_one() -> None:
    """Each of Table 1's settings reaches SB3 as the value dpsac uses (the mapping of dpsac.peers.sb3.sb3_model)."""
    from stable_baselines3.sac import policies as sac_policies

    from dpsac import nets

    for algo in ("sac", "td3"):
        cfg = resolve(Config(algo=algo, impl="sb3", env="Hopper-v5"))
        env, sp = make_env(cfg.env, 0)
        model = sb3_model(cfg, env)
        assert (model.learning_starts, model.batch_size, model.tau, model.gamma) == (1_000, 256, 0.005, 0.99)
        assert (model.train_freq.frequency, model.gradient_steps, model.buffer_size) == (1, 1, 1_000_000)
        actor = model.actor.latent_pi if algo == "sac" else model.actor.mu
        widths = [lin.out_features for lin in _linears(actor)]
        assert widths[:2] == [256, 256] and [lin.out_features for lin in _linears(model.critic.qf0)] == [256, 256, 1]
        assert len(model.critic.q_networks) == 2 and len(model.critic_target.q_networks) == 2  # twin critics
        for opt in (model.actor.optimizer, model.critic.optimizer):
            assert isinstance(opt, th.optim.Adam)
            assert opt.defaults["lr"] == 3e-4 and opt.defaults["eps"] == 1e-8  # optax.adam's epsilon
            assert opt.defaults["betas"] == (0.9, 0.999)
        if algo == "sac":
            assert model.target_entropy == -sp.act_dim
            np.testing.assert_allclose(float(model.log_ent_coef.detach().exp()), 0.2, rtol=1e-6)
            assert model.ent_coef_optimizer.defaults["lr"] == 3e-4
            assert model.target_update_interval == 1
            # the same log-std bounds; SB3's tanh correction adds 1e-6 inside its log, as dpsac's default does
            assert (sac_policies.LOG_STD_MIN, sac_policies.LOG_STD_MAX) == (nets.LOG_STD_MIN, nets.LOG_STD_MAX)
            assert model.actor.action_dist.epsilon == 1e-6
        else:
            assert (model.policy_delay, model.target_policy_noise, model.target_noise_clip) == (2, 0.2, 0.5)
            np.testing.assert_allclose(model.action_noise._sigma, np.full(sp.act_dim, 0.1))
            assert isinstance(model.actor.mu[-1], th.nn.Tanh)  # a tanh-bounded deterministic actor, as ours


def test_sb3_initialises_every_layer_as_ours() -> None:
    """PyTorch's default Linear init, U(+-1/sqrt(fan_in)) for weights and biases, output heads included: the
    distribution nets.init_mlp draws from (its own test checks ours the same way)."""
    for algo in ("sac", "td3"):
        _, _, _, _, model = _setup(algo)
        for lin in _linears(model.actor) + _linears(model.critic):
            bound = 1.0 / np.sqrt(lin.in_features)
            v = np.concatenate([lin.weight.detach().numpy().ravel(), lin.bias.detach().numpy().ravel()])
            assert np.max(np.abs(v)) <= bound and v.max() > 0.8 * bound and v.min() < -0.8 * bound
            np.testing.assert_allclose(v.std(), bound / np.sqrt(3.0), rtol=8.0 / np.sqrt(v.size))


class _Recorder(gym.Wrapper):
    """The task's own record of every step and reset seed: what a buffer should hold."""

    def __init__(self, env: gym.Env) -> None:
        super().__init__(env)
        self.steps: list[dict[str, Any]] = []
        self.reset_seeds: list[int | None] = []
        self.obs: np.ndarray | None = None

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        self.reset_seeds.append(seed)
        obs, info = self.env.reset(seed=seed, options=options)
        self.obs = obs
        return obs, info

    def step(self, action: Any) -> Any:
        obs, rew, terminated, truncated, info = self.env.step(action)
        self.steps.append(
            dict(obs=self.obs, act=np.array(action), rew=rew, next_obs=obs, terminated=terminated, truncated=truncated)
        )
        self.obs = obs
        return obs, rew, terminated, truncated, info


def _short_hopper() -> _Recorder:
    # 15-step episodes, and a narrow healthy angle: both truncations and terminations within 60 steps
    return _Recorder(gym.make("Hopper-v5", max_episode_steps=15, healthy_angle_range=(-0.1, 0.1)))


def _assert_buffer_is_the_record(rec: _Recorder, buf: dict[str, np.ndarray], n: int) -> None:
    steps = rec.steps[:n]
    assert {s["terminated"] for s in steps} == {True, False} and any(s["truncated"] for s in steps)
    for f in ("obs", "act", "next_obs"):  # on termination and truncation alike, next_obs is the final one
        np.testing.assert_allclose(buf[f][:n], np.array([s[f] for s in steps], np.float32), rtol=1e-6, err_msg=f)
    np.testing.assert_allclose(buf["rew"][:n], [s["rew"] for s in steps], rtol=1e-6)
    # termination only: a time-limit truncation is stored as 0 and bootstraps
    np.testing.assert_array_equal(buf["terminated"][:n], [float(s["terminated"]) for s in steps])


def test_both_loops_store_terminations_and_truncations_alike(tmp_path: Path) -> None:
    n = 60
    cfg = Config(
        algo="sac", env="Hopper-v5", out=str(tmp_path), total_steps=n, exploration_steps=n, eval_every=n,
        eval_episodes=1, checkpoint_every=n, hidden=(16, 16), batch_size=16,
    )  # fmt: skip
    made: list[_Recorder] = []

    def factory() -> _Recorder:
        made.append(_short_hopper())
        return made[-1]

    run_dir = train(cfg, env=factory, progress=False)
    arrays, _ = runs.load_checkpoint(run_dir)
    ours = next(r for r in made if r.reset_seeds[:1] == [episode_seed(cfg.seed, 0)])  # the training task
    _assert_buffer_is_the_record(ours, {k.removeprefix("buffer."): v for k, v in arrays.items()}, n)

    rec = _short_hopper()
    model = sb3_model(resolve(cfg.replace(impl="sb3")), rec)
    model.learn(total_timesteps=n)
    rb = model.replay_buffer
    theirs = {
        "obs": rb.observations[:n, 0],
        "act": rb.actions[:n, 0],
        "rew": rb.rewards[:n, 0],
        "next_obs": rb.next_observations[:n, 0],
        "terminated": rb.dones[:n, 0] * (1 - rb.timeouts[:n, 0]),  # what SB3's sample() hands its update
    }
    _assert_buffer_is_the_record(rec, theirs, n)


def test_first_update_comes_one_step_earlier_than_sb3s(tmp_path: Path) -> None:
    """After N random steps we update at once and act with the updated policy; SB3 acts once more with its
    untrained policy and updates after step N + 1: one update fewer (kept on purpose, docs/parity.md)."""
    n, total = 40, 50
    cfg = Config(
        algo="sac", env="Hopper-v5", out=str(tmp_path), total_steps=total, exploration_steps=n, eval_every=total,
        eval_episodes=1, log_every=total, checkpoint_every=total, hidden=(16, 16), batch_size=16,
    )  # fmt: skip
    run_dir = train(cfg, progress=False)
    ours = sum(int(row["updates"]) for row in runs.read_csv(run_dir / "progress.csv"))
    env, _ = make_env(cfg.env, 0)
    model = sb3_model(resolve(cfg.replace(impl="sb3")), env)
    calls: list[int] = []
    sb3_train = model.train

    def counting_train(gradient_steps: int, batch_size: int) -> None:
        calls.append(int(model.num_timesteps))
        sb3_train(gradient_steps=gradient_steps, batch_size=batch_size)

    model.train = counting_train
    model.learn(total_timesteps=total)
    assert ours == total - n + 1 == 11
    assert calls == list(range(n + 1, total + 1))  # SB3: after steps 41..50


class _Replayed(_Recorder):
    """SB3's task, reset from the seeds our loop resets its own from (SB3's vector env passes none after the
    first): the same episodes on both sides."""

    def __init__(self, env: gym.Env, seed: int) -> None:
        super().__init__(env)
        self.seed, self.episode = seed, 0

    def reset(self, *, seed: int | None = None, options: Any = None) -> Any:
        self.episode += 1
        return super().reset(seed=episode_seed(self.seed, self.episode - 1), options=options)


class _GivenActionNoise:
    """SB3's TD3 action noise replaced by the given draws, in call order (zero for the warm-up actions)."""

    def __init__(self, draws: list[np.ndarray]) -> None:
        self.draws = draws

    def __call__(self) -> np.ndarray:
        return self.draws.pop(0)

    def reset(self) -> None:
        pass


@pytest.mark.slow  # 150 updates through both libraries, twice: in CI's slow step, to keep the fast suite fast
@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_the_loop_runs_in_lockstep_with_sb3s(tmp_path: Path, algo: str) -> None:
    """The whole loop, not one update: our trainer and SB3's learn(), given the same randomness, execute the
    same actions on the same episodes, step after step, and end with the same weights.

    Every random draw of our run is replayed into SB3's: the initial weights, the uniform warm-up actions
    (SB3's action_space.sample), the episodes' reset seeds, each minibatch's indices (SB3's buffer gathers
    them itself, with its own termination and time-out bookkeeping) and the Gaussian noise of acting and of
    each update (SAC: SB3's rsample; TD3: its action noise and the smoothing noise's normal_), each drawn from
    our run's keys as our run draws it. batch_size = exploration_steps + 1 lines the first updates up: SB3
    acts once with its untrained policy before it updates, and our loop waits for a full minibatch. SB3's TD3
    adds its exploration noise to the warm-up actions too, ours does not (as TD3's reference code; kept,
    docs/parity.md): that noise is given as zero here. Then any difference of the loops (which policy acts
    after an update, what is stored at a termination or a truncation, when the targets or TD3's actor move)
    parts the runs at once; float32 rounding alone parts them slowly.
    """
    e, u = 100, 150  # random steps, then updates
    cfg = Config(
        algo=algo, env="Hopper-v5", out=str(tmp_path), total_steps=e + u, exploration_steps=e,  # type: ignore[arg-type]
        eval_every=e + u, eval_episodes=1, log_every=e + u, checkpoint_every=e + u, hidden=(32, 32), batch_size=e + 1,
    )  # fmt: skip
    made: list[_Recorder] = []

    def task() -> gym.Env:  # episodes of at most 20 steps, a narrow healthy angle: truncations and terminations
        return gym.make("Hopper-v5", max_episode_steps=20, healthy_angle_range=(-0.1, 0.1))

    def factory() -> _Recorder:
        made.append(_Recorder(task()))
        return made[-1]

    run_dir = train(cfg, env=factory, progress=False)
    ours = next(r for r in made if r.reset_seeds[:1] == [episode_seed(cfg.seed, 0)])
    assert any(s["truncated"] for s in ours.steps[e:]) and any(s["terminated"] for s in ours.steps[e:])

    # our run's randomness, drawn again from its seeds as the trainer and the agent draw it
    _, spaces = make_env(cfg.env)
    agent = make_agent(resolve(cfg), spaces)
    a, b = spaces.act_dim, cfg.batch_size
    init_key, act_key = jax.random.split(jax.random.PRNGKey(cfg.seed))
    state = agent.init(init_key)
    warmup = np.random.Generator(np.random.PCG64([cfg.seed, 1]))
    buffer_rng = np.random.Generator(np.random.PCG64(cfg.seed))
    acting, updating, key = [], [], state.key
    for _ in range(u):  # per step after the random ones: the action's noise, then the update's
        act_key, sub = jax.random.split(act_key)
        if algo == "sac":  # split(key, 3) -> (carry, actions at s', actions at s); SB3 samples at s first
            key, k_next, k_pi = jax.random.split(key, 3)
            acting.append(np.asarray(jax.random.normal(sub, (1, 1, a)))[0])
            updating.append([np.asarray(jax.random.normal(k, (1, b, a)))[0] for k in (k_pi, k_next)])
        else:  # split(key) -> (carry, smoothing noise)
            key, k_noise = jax.random.split(key)
            acting.append(cfg.exploration_noise * np.asarray(jax.random.normal(sub, (1, a)))[0])
            updating.append([np.asarray(jax.random.normal(k_noise, (b, a)))])

    rec = _Replayed(task(), cfg.seed)
    model = sb3_model(resolve(cfg.replace(impl="sb3")), rec)
    _load_critic(model.critic, state.critic)
    _load_critic(model.critic_target, state.critic_targ)
    if algo == "sac":
        w, bias = np.asarray(state.policy[-1]["w"][0]), np.asarray(state.policy[-1]["b"][0])
        _load_mlp(_linears(model.actor.latent_pi), state.policy[:-1], 0)
        _set(model.actor.mu, w[:, :a], bias[:a])
        _set(model.actor.log_std, w[:, a:], bias[a:])
        model.critic.optimizer.param_groups[0]["eps"] /= 2  # SB3's factor 0.5 on the critic loss (module docstring)
        given = _given_noise(rsample=[x for act, upd in zip(acting, updating, strict=True) for x in [act, *upd]])
    else:
        _load_mlp(_linears(model.actor.mu), state.actor, 0)
        _load_mlp(_linears(model.actor_target.mu), state.actor_targ, 0)
        model.action_noise = _GivenActionNoise([np.zeros(a, np.float32)] * e + acting)
        given = _given_noise(normal_=[x for upd in updating for x in upd])
    model.action_space.sample = lambda: warmup.uniform(-1.0, 1.0, a).astype(np.float32)
    rb = model.replay_buffer
    rb.sample = lambda batch_size, env=None: rb._get_samples(buffer_rng.integers(0, rb.pos, size=batch_size), env)
    with given:
        model.learn(total_timesteps=e + u)

    assert rec.reset_seeds == ours.reset_seeds  # the same episodes, ended at the same steps
    act_ours = np.array([s["act"] for s in ours.steps])
    act_theirs = np.array([s["act"] for s in rec.steps])
    np.testing.assert_allclose(act_theirs[:e], act_ours[:e], atol=1e-6)  # the warm-up: the same draws
    gap = np.max(np.abs(act_theirs - act_ours), axis=1)
    # float32 rounding grows through Adam and the dynamics (measured: to 9e-6 in 150 updates), orders
    # below what a difference of the loops makes (sampling one transition fewer: 5e-2 within 75 updates)
    assert np.max(gap) < 1e-3, f"the actions parted by {np.max(gap):.2g} at step {int(np.argmax(gap))}"

    final = runs.unflatten_named(state, runs.load_checkpoint(run_dir)[0], "agent")
    theirs_trees = [_torch_tree(model, "critic"), _torch_tree(model, "critic_target"), policy_layers(model)]
    ours_trees = [final.critic, final.critic_targ, final.policy if algo == "sac" else final.actor]
    if algo == "td3":
        ours_trees.append(final.actor_targ)
        theirs_trees.append([{"w": w[None], "b": b[None]} for w, b in _mlp_of(_linears(model.actor_target.mu))])
    diffs = np.concatenate(
        [
            np.abs(np.asarray(o) - np.asarray(t)).ravel()
            for o, t in zip(*map(jax.tree.leaves, (ours_trees, theirs_trees)), strict=True)
        ]
    )
    acting_net = ours_trees[2]
    initial = state.policy if algo == "sac" else state.actor
    moved = max(float(np.max(np.abs(np.asarray(x) - np.asarray(y)))) for x, y in zip(
        jax.tree.leaves(acting_net), jax.tree.leaves(initial), strict=True))  # fmt: skip
    assert moved > 20 * cfg.actor_lr, "the policy barely moved: nothing was compared"
    assert diffs.max() < 0.02 * moved, f"a weight parted by {diffs.max():.2g} (the policy moved by {moved:.2g})"


# --- SB3's runs as dpsac run directories (impl = "sb3")

TINY_SB3 = dict(
    env="Hopper-v5", total_steps=300, exploration_steps=200, eval_every=150, eval_episodes=2, hidden=(16, 16),
    batch_size=32, threads=1,
)  # fmt: skip


def test_an_sb3_run_is_a_dpsac_run_directory_that_a_sweep_skips_when_done(tmp_path: Path) -> None:
    from dpsac import sweep
    from dpsac.evaluate import EVAL_COLUMNS
    from dpsac.report.load import load_runs

    overrides = {k: v for k, v in TINY_SB3.items() if k not in ("env", "threads")}
    both = sweep.plan(out=tmp_path, algos=["td3"], envs=["Hopper-v5"], seeds=[0], impls=["dpsac", "sb3"])
    assert [sweep.run_name(c) for c in both.configs] == ["Hopper-v5/td3/seed_0", "Hopper-v5/sb3-td3/seed_0"]
    p = sweep.plan(out=tmp_path, algos=["td3"], envs=["Hopper-v5"], seeds=[0], impls=["sb3"], overrides=overrides)
    first = sweep.run(p, workers=1, report=lambda _: None)
    assert first.exit_code == 0 and first.count("done") == 1

    run_dir = tmp_path / "Hopper-v5" / "sb3-td3" / "seed_0"  # beside dpsac's td3/, never in it
    rows = runs.read_csv(run_dir / "eval.csv")
    assert list(rows[0]) == EVAL_COLUMNS and [int(r["step"]) for r in rows] == [150, 300]
    assert all(len(r["returns"].split()) == 2 for r in rows)
    status = runs.read_json(run_dir / "status.json")
    assert (status["state"], status["step"]) == ("done", 300)
    # written by the Recorder, as dpsac's runs are: one status.json schema, and TensorBoard's events
    assert (status["compile_s"], status["steps_with_updates"], status["population"]) == (None, 100, None)
    assert "impl" not in status and list(run_dir.glob("events.out.tfevents.*"))
    saved = runs.read_json(run_dir / "config.json")
    assert saved["config"]["impl"] == "sb3" and saved["versions"]["stable-baselines3"] and saved["versions"]["torch"]
    policy = load_policy(run_dir)  # SB3's final actor, in dpsac's policy format
    assert (policy.meta["kind"], policy.meta["hidden"], policy.meta["step"]) == ("deterministic", [16, 16], 300)
    assert policy.layers[0][0].shape == (1, 11, 16) and np.all(np.abs(policy(np.zeros(11, np.float32))) <= 1.0)
    (found,) = load_runs(tmp_path)
    assert (found.label, found.algo, found.finished, list(found.steps)) == ("sb3-td3", "td3", True, [150, 300])

    assert sweep.run(p, workers=1, report=lambda _: None).count("skipped") == 1
    # it checkpointed at its end, as a dpsac run does: resuming the finished run trains nothing more
    assert runs.checkpoint_steps(run_dir)[0] == 300
    train(p.configs[0], resume=True, progress=False)
    assert runs.read_csv(run_dir / "eval.csv") == rows
    assert runs.read_json(run_dir / "status.json")["state"] == "done"


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_an_sb3_runs_progress_csv_holds_sb3s_own_training_metrics(
    algo: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """progress.csv of an SB3 run: its updates and episodes per row, and what SB3's logger holds in dpsac's
    names; SAC's entropy (which SB3 does not log) is the mean -log pi of the actions SB3 itself sampled for its
    policy loss, caught as it computes them."""
    import stable_baselines3.sac.policies as sac_policies

    log_probs: list[float] = []
    own = sac_policies.Actor.action_log_prob

    def caught(self: Any, obs: th.Tensor) -> tuple[th.Tensor, th.Tensor]:
        a, logp = own(self, obs)
        log_probs.append(float(logp.detach().mean()))
        return a, logp

    monkeypatch.setattr(sac_policies.Actor, "action_log_prob", caught)
    cfg = Config(algo=algo, impl="sb3", out=str(tmp_path), **{**TINY_SB3, "log_every": 50})  # type: ignore[arg-type]
    run_dir = train(cfg, progress=False)
    rows = runs.read_csv(run_dir / "progress.csv")
    assert [int(r["step"]) for r in rows] == [50, 100, 150, 200, 250, 300]
    # SB3 updates after each step past its learning_starts (200): 50 updates in each of the last two rows
    assert [int(r["updates"]) for r in rows] == [0, 0, 0, 0, 50, 50]
    assert all(r["critic_loss"] == "" for r in rows[:4]) and all(float(r["critic_loss"]) > 0 for r in rows[4:])
    episodes = [int(r["episodes"]) for r in rows]
    assert episodes == sorted(episodes) and episodes[-1] >= 3
    assert all(float(r["train_length"]) >= 1 for r in rows if r["episodes"] != "0" and r["train_length"] != "")
    if algo == "td3":
        assert all(r["policy_loss"] != "" for r in rows[4:])  # every second update moved the actor
        return
    # each update samples the current states' actions first, then the next states' (in the target)
    current = log_probs[0::2]
    assert len(current) == 100
    for row, part in zip(rows[4:], (current[:50], current[50:]), strict=True):
        assert float(row["entropy"]) == pytest.approx(-np.mean(part), abs=1e-5)
        assert 0.0 < float(row["alpha"]) < cfg.init_alpha  # tuned down from 0.2: the entropy is above -dim(A)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_an_sb3_run_that_diverges_stops_as_dpsacs_runs_do(algo: str, tmp_path: Path) -> None:
    """NaN rewards from step 151 on: SB3 fails on its NaN parameters before the next progress row; the run says
    it diverged (status.json, divergence.json, DivergenceError) and keeps its last good checkpoint."""
    cfg = Config(
        algo=algo,  # type: ignore[arg-type]
        impl="sb3", env="toy_envs:NaNRewardEnv", out=str(tmp_path), total_steps=400, exploration_steps=100,
        batch_size=32, hidden=(16, 16), eval_every=100, eval_episodes=1, checkpoint_every=100, log_every=50,
    )  # fmt: skip
    with pytest.raises(DivergenceError, match=r"^run diverged at step 15\d: critic_loss.* SB3 then failed: "):
        train(cfg, progress=False)
    d = tmp_path / "toy_envs_NaNRewardEnv" / f"sb3-{algo}" / "seed_0"
    diag = runs.read_json(d / "divergence.json")
    assert (
        150 < diag["step"] < 160 and diag["non_finite"][0] == "critic_loss" and diag["metrics"]["critic_loss"] == "nan"
    )
    status = runs.read_json(d / "status.json")
    assert (status["state"], status["step"], status["error"]) == ("diverged", diag["step"], None)
    assert runs.load_checkpoint(d)[1]["step"] == 100  # the last good checkpoint is kept
    assert [int(r["step"]) for r in runs.read_csv(d / "progress.csv")] == [50, 100, 150]  # no row of NaN
