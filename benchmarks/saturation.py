"""How saturated a trained SAC policy's actions are, and what SB3's tanh correction would change on them.

SB3 computes log pi with log(1 - tanh(u)^2 + 1e-6), dpsac with the exact log-det; the two differ only where
|u| (the pre-squash action) is large. This runs each policy as it acts in training (stochastic, on its own
states), and prints the share of action dimensions with |u| > 5 and the per-step difference of the two
log-probabilities (nats). A difference near 0 means the two formulas train the same policy.

    python benchmarks/saturation.py RUN_DIR [RUN_DIR ...] [--episodes 5]
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from dpsac.envs import make_env
from dpsac.policy import load_policy


def pre_squash(policy_layers: list[tuple[np.ndarray, np.ndarray]], obs: np.ndarray, eps: np.ndarray) -> np.ndarray:
    """u = mean + std * eps of member 1 of a squashed-Gaussian policy. obs [D], eps [A] -> u [A]."""
    h = np.asarray(obs, np.float32)[None, None]  # [K=1, B=1, D]
    for i, (w, b) in enumerate(policy_layers):
        h = np.einsum("mbi,mio->mbo", h, w[:1]) + b[:1, None, :]
        if i < len(policy_layers) - 1:
            h = np.maximum(h, 0.0)
    mean, log_std = np.split(h[0, 0].astype(np.float64), 2)
    return mean + np.exp(np.clip(log_std, -20.0, 2.0)) * eps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("runs", nargs="+", help="run directories of sac or dpsac runs (their policy.json)")
    ap.add_argument("--episodes", type=int, default=5)
    ns = ap.parse_args()
    rng = np.random.default_rng(0)
    for run in ns.runs:
        policy = load_policy(run)
        if policy.meta["kind"] != "squashed_gaussian":
            raise SystemExit(f"{run}: a {policy.meta['kind']} policy has no tanh correction")
        env, _ = make_env(policy.meta["env"])
        us = []
        for ep in range(ns.episodes):
            obs, _ = env.reset(seed=ep)
            done = False
            while not done:
                u = pre_squash(policy.layers, obs, rng.normal(size=policy.meta["act_dim"]))
                us.append(u)
                obs, _, terminated, truncated, _ = env.step(np.tanh(u).astype(np.float32))
                done = terminated or truncated
        u = np.array(us)  # [steps, A], float64
        exact = 2.0 * (math.log(2.0) - u - np.logaddexp(0.0, -2.0 * u))  # log(1 - tanh(u)^2), exactly
        sb3 = np.log(1.0 - np.tanh(u) ** 2 + 1e-6)
        d = (sb3 - exact).sum(axis=1)  # log pi(exact) - log pi(SB3), per step
        print(
            f"{run}: {len(u)} steps; |u| > 5 in {np.mean(np.abs(u) > 5):.2%} of action dims "
            f"(|u| median {np.median(np.abs(u)):.2f}, 99th percentile {np.quantile(np.abs(u), 0.99):.2f}); "
            f"log pi exact - SB3's: mean {d.mean():.4f}, 99th percentile {np.quantile(d, 0.99):.4f}, "
            f"max {d.max():.2f} nats per step"
        )


if __name__ == "__main__":
    main()
