"""The algorithm registry: each algorithm said once in agents/, and one registered from here alone trains,
evaluates and exports through the same paths as the built-in ones."""

from __future__ import annotations

import json
import subprocess
import sys
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import cast

import numpy as np
import pytest

from dpsac import Config, ConfigError, load_policy, train
from dpsac.agents import Agent, Algorithm, algorithm, names, register, resolve, unregister
from dpsac.cli import main
from dpsac.config import ALGOS, Algo
from dpsac.envs import Spaces
from dpsac.policy import KINDS

from helpers import read_rows

FIXED = "sac-fixed-alpha"


def _fixed_alpha_sac(cfg: Config, spaces: Spaces) -> Agent:
    from dpsac.agents.sac import SACAgent

    return SACAgent(cfg.replace(autotune=False), spaces)  # the same agent, its temperature left at init_alpha


FIXED_ALPHA_SAC = Algorithm(
    FIXED,
    "SAC (fixed alpha)",
    _fixed_alpha_sac,
    "squashed_gaussian",
    options=frozenset({"init_alpha", "target_entropy", "tanh_eps", "target_update_interval"}),
)


@contextmanager
def registered(extra: Algorithm) -> Iterator[Algorithm]:
    register(extra)
    try:
        yield extra
    finally:
        unregister(extra.name)  # no other test may see it


def test_the_built_in_algorithms_are_the_configs_choices() -> None:
    assert names() == ALGOS  # --algo's choices and the registry agree, in order
    assert all(algorithm(n).policy_kind in KINDS for n in names())
    assert [algorithm(n).sb3 for n in names()] == [None, "SAC", "TD3"]
    assert [algorithm(n).stochastic for n in names()] == [True, True, False]


def test_the_reports_labels_are_the_registrys() -> None:
    from dpsac.report.stats import DISPLAY  # the report never imports the agents, so it keeps its own copy

    assert {n: DISPLAY[n] for n in names()} == {n: algorithm(n).label for n in names()}


def test_resolve_takes_k_and_its_rule_from_the_algorithm() -> None:
    assert [resolve(Config(algo=cast(Algo, n))).n_policies for n in names()] == [2, 1, 1]
    assert resolve(Config(algo="dpsac", n_policies=3)).n_policies == 3
    with pytest.raises(ConfigError, match=r"^n_policies=2 is invalid: must be 1 for td3 \(use --algo dpsac\)$"):
        resolve(Config(algo="td3", n_policies=2))
    with pytest.raises(ConfigError, match=r"^algo='ddpg' is invalid: must be one of dpsac, sac, td3$"):
        resolve(Config(algo=cast(Algo, "ddpg")))
    with pytest.raises(ConfigError, match=r"^algo=\['sac'\] is invalid"):  # as a damaged config.json may hold it
        algorithm(["sac"])


def test_register_refuses_a_taken_name_a_bad_name_and_an_unknown_option() -> None:
    with pytest.raises(ValueError, match="registered already"):
        register(FIXED_ALPHA_SAC.__class__(**{**FIXED_ALPHA_SAC.__dict__, "name": "sac"}))
    with pytest.raises(ValueError, match="cannot name a run directory"):
        register(FIXED_ALPHA_SAC.__class__(**{**FIXED_ALPHA_SAC.__dict__, "name": "../sac"}))
    with pytest.raises(ValueError, match=r"options \['alpha'\] are not Config fields"):
        register(FIXED_ALPHA_SAC.__class__(**{**FIXED_ALPHA_SAC.__dict__, "options": frozenset({"alpha"})}))
    assert names() == ALGOS


def test_the_registry_imports_no_jax() -> None:
    # a configuration is resolved before --threads configures JAX, and a policy file checked without it
    code = (
        "import sys\n"
        "from dpsac.agents import resolve\n"
        "from dpsac.config import Config\n"
        "resolve(Config(algo='td3'))\n"
        "assert not [m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'optax'))]\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)


@pytest.mark.slow
def test_an_algorithm_registered_here_trains_evaluates_and_exports(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    import onnxruntime as ort

    with registered(FIXED_ALPHA_SAC):
        cfg = Config(
            algo=cast(Algo, FIXED),
            env="toy_envs:PointEnv",
            out=str(tmp_path),
            total_steps=300,
            exploration_steps=100,
            eval_every=300,
            eval_episodes=2,
            bias_episodes=1,  # the diagnostic asks the registry whether the algorithm acts stochastically
            log_every=100,
            checkpoint_every=300,
            hidden=(16, 16),
            batch_size=32,
            gamma=0.8,  # episodes of 50 steps: a short horizon keeps the bias diagnostic's steps
            init_alpha=0.3,
        )
        run_dir = train(cfg, progress=False)
        assert run_dir.parts[-2:] == (FIXED, "seed_0")  # its name is its runs' directory, as a built-in's
        assert json.loads((run_dir / "config.json").read_text())["config"]["n_policies"] == 1
        alphas = [float(r["alpha"]) for r in read_rows(run_dir / "progress.csv") if r["alpha"]]
        assert alphas and alphas == pytest.approx([0.3] * len(alphas))  # its own agent trained: alpha never moved
        (row,) = read_rows(run_dir / "eval.csv")
        assert row["step"] == "300" and row["bias_logp"] != ""  # a stochastic policy's log-density

        policy = load_policy(run_dir)
        assert (policy.meta["algo"], policy.meta["kind"], policy.n_members) == (FIXED, "squashed_gaussian", 1)
        args = ["eval", str(run_dir), "--episodes", "2", "--env", "toy_envs:PointEnv", "--json"]
        assert main(args) == 0
        result = json.loads(capsys.readouterr().out)
        assert result["episodes"] == 2 and result["step"] == 300

        onnx = tmp_path / "policy.onnx"
        assert main(["export", str(run_dir), "--format", "onnx", "--out", str(onnx)]) == 0
        capsys.readouterr()
        obs = np.linspace(-5.0, 5.0, 8, dtype=np.float32)[:, None]  # [B, 1]
        session = ort.InferenceSession(str(onnx), providers=["CPUExecutionProvider"])
        np.testing.assert_allclose(session.run(None, {"obs": obs})[0], policy(obs), atol=1e-5)

    assert FIXED not in names()
    with pytest.raises(ConfigError, match=f"algo='{FIXED}' is invalid"):
        resolve(cfg)
