"""Learning checks (slow; CI runs them in their own step): each algorithm solves Pendulum-v1."""

from __future__ import annotations

from pathlib import Path

import pytest

from dpsac import Config, train
from dpsac.config import Algo, MatmulDtype

from helpers import read_rows

# Pendulum's returns run from about -1,600 (random) to about -150 (solved); -300 is a swing-up that holds.
THRESHOLD = -300.0
# Steps per check: SAC and DP-SAC are at about -120 by 10k (every case here, float32 and bfloat16, measured
# at 2.5k intervals), TD3 learns later (seed 0 is still at -314 at 10k) and keeps 15k; the checks are the bulk of
# CI's slow step, so each runs only as long as its algorithm needs, with 2.5k steps of margin past the swing-up.
STEPS: dict[Algo, int] = {"dpsac": 10_000, "sac": 10_000, "td3": 15_000}


@pytest.mark.slow
@pytest.mark.parametrize(
    ("algo", "seed", "matmul_dtype"),
    # two seeds of each algorithm; SAC's and DP-SAC's second runs with bfloat16 matmuls (opt-in), which must
    # learn as float32's do (TD3's networks take the same path, test_agents.py): one check covers both questions
    [
        ("dpsac", 0, "float32"),
        ("dpsac", 1, "bfloat16"),
        ("sac", 0, "float32"),
        ("sac", 1, "bfloat16"),
        ("td3", 0, "float32"),
        ("td3", 1, "float32"),
    ],
)
def test_learns_pendulum(algo: Algo, seed: int, matmul_dtype: MatmulDtype, tmp_path: Path) -> None:
    cfg = Config(
        algo=algo, env="Pendulum-v1", seed=seed, total_steps=STEPS[algo], eval_every=2_500, eval_episodes=5,
        out=str(tmp_path), matmul_dtype=matmul_dtype,
    )  # fmt: skip
    d = train(cfg, progress=False)
    evals = read_rows(d / "eval.csv")
    assert int(evals[-1]["step"]) == STEPS[algo]
    final = float(evals[-1]["return_mean"])
    assert final > THRESHOLD, (
        f"{algo} seed {seed} ({matmul_dtype}): final evaluation {final:.1f} (curve: "
        + ", ".join(f"{r['step']}:{float(r['return_mean']):.0f}" for r in evals)
        + ")"
    )
