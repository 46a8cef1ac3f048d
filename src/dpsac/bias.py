"""The estimation-bias diagnostic (``--bias-episodes N``): the critics' estimate against the return it estimates.

As TD3's paper measured overestimation (its Figures 1 and 2), at each evaluation N episodes of the policy as it
acts in training (SAC and DP-SAC: the stochastic selected action; TD3: its actor without exploration noise)
record, at every step t, the critics' Q_i(s_t, a_t) and what actually followed. A soft critic estimates the soft
return

    r_t + sum_{k>=1} gamma^k (r_{t+k} - alpha log pi(a_{t+k} | s_{t+k})),

the reward part plus an entropy part, with the log-probability of the action executed (the selected member's
under DP-SAC); TD3's critic the discounted sum of rewards alone. The two parts are kept apart, so that "the
entropy term is overestimated" is a number: the entropy term that was realised, against the one the critics
imply (their estimate minus the realised reward part).

Steps whose return a time limit cut short are dropped (``kept``): the return from t misses a tail weighted
gamma^(T - t), so only steps whose missing weight is at most ``TAIL_WEIGHT`` count. Terminated episodes keep
every step: nothing follows a termination.

Nothing here changes training: the episodes run on the evaluation environment after the deterministic ones
(each evaluation resets it from its own seed), from their own seed and their own random key.
"""

from __future__ import annotations

import functools
import math
import operator
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from dpsac.episodes import play

# A truncated episode's step t counts when the tail its return misses weighs gamma^(T - t) <= this: its realised
# return is then short of the true one by at most 1% of a value of the same scale.
TAIL_WEIGHT = 0.01

# eval.csv columns, in this order, after the evaluation's own (see ``columns`` for DP-SAC's per-member ones)
COLUMNS = [
    "bias_q1",  # mean over the counted steps of Q_1(s_t, a_t)
    "bias_q2",
    "bias_q_min",  # min_i Q_i: what the backup uses
    "bias_return",  # the realised (soft, for SAC) return from t
    "bias",  # bias_q_min - bias_return
    "bias_norm",  # bias / |bias_return|
    "bias_entropy",  # the realised entropy part, sum_{k>=1} gamma^k (-alpha log pi(a_{t+k}|s_{t+k}))
    "bias_implied_entropy",  # bias_q_min minus the realised reward part: the entropy part the critics imply
    "bias_entropy_share",  # bias_entropy / |bias_return|
    "bias_implied_entropy_share",  # bias_implied_entropy / |bias_q_min|
    "bias_logp",  # mean log pi(a_t|s_t) of the executed action (empty for TD3)
    "bias_alpha",  # mean temperature of the executed action's member (0 for TD3)
    "bias_episode_return",  # mean undiscounted return of the diagnostic's episodes
    "bias_steps",  # steps counted, over all episodes
    "bias_dropped",  # steps dropped from truncated episodes' ends
]


def columns(k: int) -> list[str]:
    """The diagnostic's eval.csv columns for a policy ensemble of ``k`` members (per member where k > 1: how
    often it acted, and its mean log-probability of its own sample)."""
    per_member = [f"bias_{name}_{j + 1}" for name in ("selected", "logp") for j in range(k)] if k > 1 else []
    return [*COLUMNS, *per_member]


def seed(run_seed: int) -> int:
    """The diagnostic's environment seed, apart from the training and evaluation streams; every evaluation
    starts from it (common random numbers, as the evaluation's own episodes)."""
    return int(np.random.SeedSequence([run_seed, 0xB1A5]).generate_state(1)[0])


def key_seed(run_seed: int, step: int) -> int:
    """The seed of the diagnostic's action noise at one evaluation (never the training's acting key)."""
    return int(np.random.SeedSequence([run_seed, 0xB1A5, step]).generate_state(1)[0])


def tail_steps(gamma: float) -> int:
    """How many last steps of a truncated episode are dropped: the least n with gamma^n <= TAIL_WEIGHT."""
    if gamma <= 0.0:
        return 0
    if gamma >= 1.0:
        return math.inf  # type: ignore[return-value]  # undiscounted: no truncated step's return is complete
    return math.ceil(math.log(TAIL_WEIGHT) / math.log(gamma) - 1e-12)


def kept(length: int, truncated: bool, gamma: float) -> int:
    """The first steps of an episode of ``length`` steps whose realised return counts."""
    return max(length - tail_steps(gamma), 0) if truncated else length


def realised_returns(
    rew: np.ndarray, logp: np.ndarray, alpha: np.ndarray, gamma: float
) -> tuple[np.ndarray, np.ndarray]:
    """One episode's realised returns from every step: (reward part, entropy part), each [T].

    reward part G_t = sum_{k>=0} gamma^k r_{t+k}; entropy part H_t = sum_{k>=1} gamma^k (-alpha_{t+k} logp_{t+k});
    the soft return is their sum. Both stop at the episode's end. Float64, by backward recursion.
    """
    rew, ent = np.asarray(rew, np.float64), -np.asarray(alpha, np.float64) * np.asarray(logp, np.float64)
    g, h = np.zeros_like(rew), np.zeros_like(rew)
    g_next = h_next = 0.0
    for t in range(len(rew) - 1, -1, -1):
        g[t] = g_next = rew[t] + gamma * g_next
        h[t] = h_next
        h_next = gamma * (ent[t] + h_next)  # H_{t-1} = gamma (-alpha_t logp_t + H_t)
    return g, h


@dataclass(frozen=True)
class Probe:
    """What the diagnostic reads at one step, for one observation (host arrays)."""

    act: np.ndarray  # [A] in [-1, 1]
    logp: float  # log pi(a|s) of the executed action (0 for TD3)
    alpha: float  # the executed member's temperature (0 for TD3)
    q: np.ndarray  # [M] every critic's Q_i(s, a)
    member: int  # which policy acted
    member_logp: np.ndarray  # [K] each member's log-prob of its own sample


@dataclass
class Episode:
    rew: list[float]
    logp: list[float]
    alpha: list[float]
    q: list[np.ndarray]
    member: list[int]
    member_logp: list[np.ndarray]
    truncated: bool = False


def run_episodes(probe: Callable[[np.ndarray], Probe], env: gym.Env, n: int, seed: int) -> list[Episode]:
    """``n`` episodes acting by ``probe``, on a task whose actions are rescaled to [-1, 1] (``make_env``)."""
    return [
        Episode(
            rew=ep.rewards,
            logp=[p.logp for p in ep.decisions],
            alpha=[p.alpha for p in ep.decisions],
            q=[p.q for p in ep.decisions],
            member=[p.member for p in ep.decisions],
            member_logp=[p.member_logp for p in ep.decisions],
            truncated=ep.truncated,
        )
        for ep in play(probe, _action, env, n, seed)
    ]


def _action(p: Probe) -> np.ndarray:
    return p.act


def summarise(
    episodes: list[Episode], gamma: float, k: int, stochastic: bool, reward_scale: float = 1.0
) -> dict[str, Any]:
    """The eval.csv figures of one evaluation's episodes (``columns(k)``), over the counted steps of all of them.

    Rewards are scaled by ``reward_scale`` as the buffer stores them, so that the realised return is in the
    critics' units. ``stochastic``: the policy has a density (SAC, DP-SAC); TD3's log-prob column is left empty.
    """
    q, g, h, logp, alpha, member, member_logp = [], [], [], [], [], [], []
    dropped = 0
    for ep in episodes:
        n = kept(len(ep.rew), ep.truncated, gamma)
        dropped += len(ep.rew) - n
        g_ep, h_ep = realised_returns(
            np.asarray(ep.rew) * reward_scale, np.asarray(ep.logp), np.asarray(ep.alpha), gamma
        )
        q += ep.q[:n]
        g.append(g_ep[:n])
        h.append(h_ep[:n])
        logp += ep.logp[:n]
        alpha += ep.alpha[:n]
        member += ep.member[:n]
        member_logp += ep.member_logp[:n]
    steps = len(q)
    row: dict[str, Any] = {
        "bias_steps": steps,
        "bias_dropped": dropped,
        "bias_episode_return": float(np.mean([_step_by_step(ep.rew) for ep in episodes])),
    }
    if steps == 0:  # every step dropped (episodes too short for gamma): the figures stay empty
        return row
    q_arr = np.asarray(q, np.float64)  # [steps, M]
    reward_part, entropy_part = np.concatenate(g), np.concatenate(h)
    q_min, ret = float(np.mean(q_arr.min(axis=1))), float(np.mean(reward_part + entropy_part))
    entropy, implied = float(np.mean(entropy_part)), q_min - float(np.mean(reward_part))
    row.update(
        {
            **{f"bias_q{i + 1}": float(m) for i, m in enumerate(q_arr.mean(axis=0))},
            "bias_q_min": q_min,
            "bias_return": ret,
            "bias": q_min - ret,
            "bias_norm": _ratio(q_min - ret, abs(ret)),
            "bias_entropy": entropy,
            "bias_implied_entropy": implied,
            "bias_entropy_share": _ratio(entropy, abs(ret)),
            "bias_implied_entropy_share": _ratio(implied, abs(q_min)),
            "bias_alpha": float(np.mean(alpha)),
        }
    )
    if stochastic:
        row["bias_logp"] = float(np.mean(logp))
    if k > 1:
        acted = np.bincount(np.asarray(member), minlength=k) / steps
        mean_logp = np.mean(np.asarray(member_logp, np.float64), axis=0)
        row.update({f"bias_selected_{j + 1}": float(acted[j]) for j in range(k)})
        row.update({f"bias_logp_{j + 1}": float(mean_logp[j]) for j in range(k)})
    return row


def _ratio(a: float, b: float) -> float:
    return a / b if b > 0 else math.nan


def _step_by_step(rewards: list[float]) -> float:
    """The rewards summed in order, one addition a step: Python 3.12's sum() compensates its rounding, 3.11's
    does not, and a run's digits must not follow the interpreter."""
    return functools.reduce(operator.add, rewards, 0.0)
