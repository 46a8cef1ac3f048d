"""Shared test helpers: short real runs and run-directory readers."""

from __future__ import annotations

import csv
import itertools
import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np

from dpsac import Config, train
from dpsac.envs import Spaces

# Short but real: Hopper-v5 in MuJoCo, evaluations and checkpoints every 1,000 steps. Networks and minibatch
# are smaller than Table 1's to keep the suite fast; the algorithms and the loop are the same.
SHORT: dict[str, Any] = dict(
    env="Hopper-v5",
    total_steps=2_000,
    eval_every=1_000,
    eval_episodes=2,
    log_every=500,
    checkpoint_every=1_000,
    hidden=(64, 64),
    batch_size=64,
)

# Smaller still, for the runs that test the loop's bookkeeping (resume, damage, failures) rather than learning:
# every 100 steps an evaluation and a checkpoint; files that use it share its compiled programs
TINY: dict[str, Any] = dict(
    exploration_steps=100,
    batch_size=32,
    hidden=(16, 16),
    eval_every=100,
    eval_episodes=1,
    log_every=50,
    checkpoint_every=100,
)


def short_run(out: Path, algo: str, **overrides: Any) -> Path:
    return train(Config(algo=algo, out=str(out), **{**SHORT, **overrides}), progress=False)  # type: ignore[arg-type]


def dpsac_eval(run_dir: Path, episodes: int) -> dict[str, Any]:
    """`dpsac eval RUN_DIR --episodes N --json` in a process of its own, as a user runs it; its JSON result."""
    out = subprocess.run(
        [sys.executable, "-m", "dpsac.cli", "eval", str(run_dir), "--episodes", str(episodes), "--json"],
        capture_output=True,
        text=True,
        timeout=120,
        check=True,
    )
    result: dict[str, Any] = json.loads(out.stdout)
    return result


def read_rows(path: Path) -> list[dict[str, str]]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def without(rows: list[dict[str, str]], *columns: str) -> list[dict[str, str]]:
    return [{k: v for k, v in r.items() if k not in columns} for r in rows]


def random_policy(run_dir: Path, cfg: Config, spaces: Spaces, seed: int) -> list[dict[str, Any]]:
    """Write ``run_dir``'s final policy as the trainer does, with initial weights and no training; returns them.

    PyTorch-style initial weights, drawn with numpy: JAX's eager initialisation compiles for seconds per shape.
    """
    import jax.numpy as jnp

    from dpsac.agents import algorithm, make_agent
    from dpsac.policy import save_agent_policy

    k = make_agent(cfg, spaces).k
    sizes = [spaces.obs_dim, *cfg.hidden, spaces.act_dim * (2 if algorithm(cfg.algo).stochastic else 1)]
    rng = np.random.default_rng(seed)
    params = [
        {
            "w": jnp.asarray(rng.uniform(-1, 1, (k, n_in, n_out)) / np.sqrt(n_in), jnp.float32),
            "b": jnp.asarray(rng.uniform(-1, 1, (k, n_out)) / np.sqrt(n_in), jnp.float32),
        }
        for n_in, n_out in itertools.pairwise(sizes)
    ]
    run_dir.mkdir(parents=True, exist_ok=True)
    save_agent_policy(run_dir, cfg, spaces, params, step=123)
    return params


EVAL_HEADER = "step,return_mean,return_std,returns,lengths,wall_time\n"


def write_run(
    root: Path,
    env: str,
    label: str,
    seed: int,
    evals: list[tuple[int, float]],
    state: str = "done",
    step: int | None = None,
    total: int = 300_000,
    algo: str | None = None,
    bias: list[dict[str, float]] | None = None,
) -> Path:
    """``bias``: the bias diagnostic's columns of each evaluation (one dict per row, the same keys in each)."""
    d = root / env / label / f"seed_{seed}"
    d.mkdir(parents=True)
    extra = bias or [{} for _ in evals]
    cols = list(extra[0]) if extra else []
    rows = "".join(
        f"{s},{r!r},0.0,{r!r} {r!r},1000 1000,{s / 1000}" + "".join(f",{extra[i][c]!r}" for c in cols) + "\n"
        for i, (s, r) in enumerate(evals)
    )
    (d / "eval.csv").write_text(EVAL_HEADER.rstrip("\n") + "".join(f",{c}" for c in cols) + "\n" + rows)
    config = {"env": env, "algo": algo or label, "seed": seed, "total_steps": total}
    hardware = {"cpu": "Some CPU", "cpu_count": 2, "jax_backend": "cpu"}
    provenance = {"git_commit": "abc123", "versions": {"dpsac": "0.1.0"}, "hardware": hardware}
    (d / "config.json").write_text(json.dumps({"config": config, **provenance}))
    reached = step if step is not None else (evals[-1][0] if evals else 0)
    status = {"state": state, "step": reached, "total_steps": total, "train_time_s": 30.0}
    (d / "status.json").write_text(json.dumps(status))
    return d
