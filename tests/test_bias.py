"""The estimation-bias diagnostic against answers known exactly: realised returns, the entropy part, the
truncation rule, and whole runs on a task whose true discounted return is analytic."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from dpsac import Config, bias, train

from helpers import read_rows


def constant_return(t: np.ndarray, length: int, gamma: float) -> np.ndarray:
    """Reward 1 at every step of an episode of ``length`` steps: the discounted return from step t."""
    return (1.0 - gamma ** (length - t)) / (1.0 - gamma)


def test_realised_return_of_a_constant_reward_is_the_geometric_sum() -> None:
    g, h = bias.realised_returns(np.ones(50), np.zeros(50), np.zeros(50), 0.9)
    np.testing.assert_allclose(g, constant_return(np.arange(50), 50, 0.9), rtol=1e-13)
    assert np.all(h == 0.0)


def test_entropy_part_adds_minus_alpha_logp_from_the_next_step_on() -> None:
    rng = np.random.default_rng(0)
    rew, logp, alpha, gamma = rng.normal(size=30), rng.normal(size=30), rng.uniform(0.1, 0.3, 30), 0.95
    g, h = bias.realised_returns(rew, logp, alpha, gamma)
    for t in (0, 7, 28, 29):  # the definitions, summed directly
        ks = np.arange(t, 30)
        assert g[t] == pytest.approx(np.sum(gamma ** (ks - t) * rew[ks]), rel=1e-12)
        assert h[t] == pytest.approx(np.sum(gamma ** (ks[1:] - t) * -alpha[ks[1:]] * logp[ks[1:]]), rel=1e-12, abs=0)
    # constant log-prob -c at temperature a: H_t = a c gamma (1 - gamma^(T-1-t)) / (1 - gamma)
    _, h = bias.realised_returns(np.zeros(40), np.full(40, -2.0), np.full(40, 0.5), 0.9)
    steps = np.arange(40)
    np.testing.assert_allclose(h, 0.5 * 2.0 * 0.9 * (1 - 0.9 ** (39 - steps)) / (1 - 0.9), rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize(("gamma", "n"), [(0.99, 459), (0.9, 44), (0.8, 21), (0.0, 0)])
def test_truncated_episodes_drop_the_steps_whose_missing_tail_outweighs_one_percent(gamma: float, n: int) -> None:
    assert bias.tail_steps(gamma) == n
    if gamma > 0:
        assert gamma**n <= bias.TAIL_WEIGHT < gamma ** (n - 1)  # the least such n
    assert bias.kept(1000, True, gamma) == 1000 - n
    assert bias.kept(1000, False, gamma) == 1000  # nothing follows a termination: every step counts
    assert bias.kept(n // 2, True, gamma) == 0


def episode(length: int, truncated: bool, logp: float = 0.0, alpha: float = 0.0, q: float = 3.0) -> bias.Episode:
    return bias.Episode(
        rew=[1.0] * length,
        logp=[logp] * length,
        alpha=[alpha] * length,
        q=[np.array([q, q + 1.0])] * length,
        member=[0] * length,
        member_logp=[np.array([logp])] * length,
        truncated=truncated,
    )


def test_summary_counts_terminated_steps_and_drops_truncated_tails() -> None:
    gamma = 0.8  # 21 steps dropped from a truncated end
    row = bias.summarise([episode(30, truncated=False), episode(50, truncated=True)], gamma, 1, stochastic=False)
    expected = np.concatenate([constant_return(np.arange(30), 30, gamma), constant_return(np.arange(29), 50, gamma)])
    assert row["bias_steps"] == 30 + 29 and row["bias_dropped"] == 21
    assert row["bias_return"] == pytest.approx(expected.mean(), rel=1e-12)
    assert row["bias_q_min"] == 3.0 and row["bias_q1"] == 3.0 and row["bias_q2"] == 4.0
    assert row["bias"] == pytest.approx(3.0 - expected.mean(), rel=1e-12)
    assert row["bias_norm"] == pytest.approx((3.0 - expected.mean()) / expected.mean(), rel=1e-12)
    assert row["bias_entropy"] == 0.0 and "bias_logp" not in row  # TD3: no density, no entropy part
    assert row["bias_episode_return"] == 40.0


def test_summary_of_a_soft_return_splits_reward_and_entropy_parts() -> None:
    gamma, alpha, logp = 0.9, 0.2, -1.5
    row = bias.summarise([episode(20, truncated=False, logp=logp, alpha=alpha)], gamma, 1, stochastic=True)
    t = np.arange(20)
    reward_part = constant_return(t, 20, gamma)
    entropy_part = alpha * -logp * gamma * (1 - gamma ** (19 - t)) / (1 - gamma)
    assert row["bias_entropy"] == pytest.approx(entropy_part.mean(), rel=1e-12)
    assert row["bias_return"] == pytest.approx((reward_part + entropy_part).mean(), rel=1e-12)
    assert row["bias_implied_entropy"] == pytest.approx(3.0 - reward_part.mean(), rel=1e-12)
    assert row["bias_logp"] == logp and row["bias_alpha"] == pytest.approx(alpha)


def test_summary_gives_each_members_share_and_log_prob() -> None:
    ep = episode(10, truncated=False)
    ep.member = [0, 1, 1, 1, 0, 1, 1, 1, 1, 0]
    ep.member_logp = [np.array([-1.0, -3.0])] * 10
    row = bias.summarise([ep], 0.9, 2, stochastic=True)
    assert (row["bias_selected_1"], row["bias_selected_2"]) == (0.3, 0.7)
    assert (row["bias_logp_1"], row["bias_logp_2"]) == (-1.0, -3.0)
    assert set(row) == set(bias.columns(2))


def test_a_summary_with_every_step_dropped_leaves_the_figures_empty() -> None:
    row = bias.summarise([episode(10, truncated=True)], 0.99, 1, stochastic=True)
    assert row == {"bias_steps": 0, "bias_dropped": 10, "bias_episode_return": 10.0}


@pytest.mark.slow  # two real runs with the diagnostic, compile-bound (about 25 s): CI's slow step
@pytest.mark.parametrize("algo", ["td3", "dpsac"])
def test_a_run_on_a_task_with_a_known_return_records_it_exactly(tmp_path: Path, algo: str) -> None:
    """Reward 1 at every step, truncated at 50 steps: the realised reward part is known to float64 rounding, for
    TD3 as its whole return, for DP-SAC beside the entropy part its own log-probs make."""
    gamma, episodes = 0.8, 2
    cfg = Config(
        algo=algo,  # type: ignore[arg-type]
        env="toy_envs:ConstantRewardEnv",
        out=str(tmp_path),
        total_steps=400,
        exploration_steps=200,
        eval_every=200,
        eval_episodes=1,
        bias_episodes=episodes,
        hidden=(16, 16),
        batch_size=32,
        gamma=gamma,
        log_every=100,
        checkpoint_every=400,
    )
    rows = read_rows(train(cfg, progress=False) / "eval.csv")
    reward_part = constant_return(np.arange(50 - bias.tail_steps(gamma)), 50, gamma).mean()
    assert [r["step"] for r in rows] == ["200", "400"]
    for r in rows:
        assert int(r["bias_steps"]) == episodes * 29 and int(r["bias_dropped"]) == episodes * 21
        assert float(r["bias_episode_return"]) == 50.0
        assert float(r["bias_return"]) - float(r["bias_entropy"]) == pytest.approx(reward_part, rel=1e-12)
        assert float(r["bias_implied_entropy"]) == pytest.approx(float(r["bias_q_min"]) - reward_part, rel=1e-9)
        assert float(r["bias_q_min"]) <= min(float(r["bias_q1"]), float(r["bias_q2"]))
        if algo == "td3":
            assert float(r["bias_entropy"]) == 0.0 and r["bias_logp"] == "" and r["bias_alpha"] == "0.0"
        else:
            assert float(r["bias_entropy"]) != 0.0 and math.isfinite(float(r["bias_logp"]))
            assert float(r["bias_selected_1"]) + float(r["bias_selected_2"]) == pytest.approx(1.0)
