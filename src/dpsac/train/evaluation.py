"""What one seed's evaluation adds to eval.csv: its deterministic episodes, and the bias diagnostic's episodes
of the policy as it acts in training (``dpsac.bias``)."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

import numpy as np

from dpsac.config import Config
from dpsac.evaluate import eval_row, run_episodes
from dpsac.runs import eval_seed
from dpsac.train.lanes import Lane
from dpsac.train.step import Step

if TYPE_CHECKING:
    from dpsac.agents import Agent


def evaluate(
    step: Step, policy: Any, lane: Lane, cfg: Config, at: int, train_time: float
) -> tuple[dict[str, Any], list[float]]:
    """The eval.csv row of ``lane`` at step ``at`` from ``cfg.eval_episodes`` deterministic episodes of
    ``policy``, and the episodes' returns."""

    def act(o: np.ndarray) -> np.ndarray:
        return np.asarray(step.greedy(policy, o))

    returns, lengths = run_episodes(act, lane.eval_env, cfg.eval_episodes, eval_seed(lane.cfg.seed))
    return eval_row(at, returns, lengths, train_time), returns


def bias_columns(step: Step, agent: Agent, state: Any, lane: Lane, cfg: Config, at: int) -> dict[str, Any]:
    """The bias diagnostic's eval.csv figures for one seed's agent ``state`` at step ``at``."""
    import jax

    from dpsac import bias
    from dpsac.agents import algorithm

    key = jax.random.PRNGKey(bias.key_seed(lane.cfg.seed, at))

    def probe(obs: np.ndarray) -> bias.Probe:
        nonlocal key
        p, key = step.probe(state, obs, key)
        p = jax.device_get(p)
        return bias.Probe(p.act, float(p.logp), float(p.alpha), p.q, int(p.member), p.member_logp)

    episodes = bias.run_episodes(probe, lane.eval_env, cfg.bias_episodes, bias.seed(lane.cfg.seed))
    return bias.summarise(episodes, cfg.gamma, agent.k, algorithm(cfg.algo).stochastic, cfg.reward_scale)
