"""Using a trained policy: load_policy (numpy alone) and the ONNX / safetensors exports act as the JAX policy does."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import onnxruntime as ort
import pytest

from dpsac import losses, nets
from dpsac.agents import make_agent, resolve
from dpsac.cli import main
from dpsac.config import Config, ConfigError
from dpsac.envs import Spaces
from dpsac.export import export
from dpsac.policy import load_policy

from helpers import random_policy

# Hopper's sizes with uneven bounds, so that the rescaling from [-1, 1] is exercised too
SPACES = Spaces(obs_dim=11, act_dim=3, act_low=(-2.0, -1.0, 0.0), act_high=(2.0, 1.0, 0.5))
CASES: dict[str, dict[str, Any]] = {
    "dpsac": {"algo": "dpsac"},  # min-logp, the paper's formulas
    "dpsac-max-logp": {"algo": "dpsac", "select": "max-logp"},
    "dpsac-eval-1": {"algo": "dpsac", "eval_policy": "1"},
    "dpsac-eval-2": {"algo": "dpsac", "eval_policy": "2"},
    "sac": {"algo": "sac"},
    "td3": {"algo": "td3"},
}
TOL = 1e-5


class Case:
    """A policy written exactly as the trainer writes its final one, and the JAX agent that acts with it."""

    def __init__(self, root: Path, name: str, obs: np.ndarray) -> None:
        self.cfg = resolve(Config(env="Hopper-v5", hidden=(64, 64), **CASES[name]))
        self.agent = make_agent(self.cfg, SPACES)
        self.dir = root / name
        self.params = random_policy(self.dir, self.cfg, SPACES, seed=len(name))
        self.greedy = np.asarray(jax.jit(self.agent.greedy)(self.params, obs))  # [-1, 1]
        low, high = np.asarray(SPACES.act_low), np.asarray(SPACES.act_high)
        self.actions = low + (self.greedy + 1.0) * 0.5 * (high - low)  # in the task's bounds


@pytest.fixture(scope="module")
def cases(tmp_path_factory: pytest.TempPathFactory, obs: np.ndarray) -> dict[str, Case]:
    root = tmp_path_factory.mktemp("policies")
    return {name: Case(root, name, obs) for name in CASES}


@pytest.fixture(scope="module")
def obs() -> np.ndarray:
    # wide enough that some means saturate tanh and the two members' log-probs differ in sign and size
    return np.random.default_rng(0).normal(0.0, 4.0, size=(256, SPACES.obs_dim)).astype(np.float32)


def selected(case: Case, obs: np.ndarray) -> np.ndarray:
    """The member the JAX policy selects for each observation (SPEC A4: the rule at the mean actions)."""
    mean, log_std = nets.policy_dist(case.params, jnp.asarray(obs))
    return np.asarray(losses.select(nets.mean_action(mean, log_std)[1], case.cfg.select, "sample"))


@pytest.mark.parametrize("name", ["dpsac", "dpsac-max-logp"])
def test_both_members_are_selected_on_these_observations(cases: dict[str, Case], obs: np.ndarray, name: str) -> None:
    """Otherwise the selection checks below would pass with the selection broken."""
    assert set(selected(cases[name], obs).tolist()) == {0, 1}


@pytest.mark.parametrize("name", CASES)
def test_load_policy_acts_as_the_jax_policy(cases: dict[str, Case], obs: np.ndarray, name: str) -> None:
    case = cases[name]
    policy = load_policy(case.dir)
    np.testing.assert_allclose(policy.normalized(obs), case.greedy, atol=TOL)
    np.testing.assert_allclose(policy(obs), case.actions, atol=TOL)
    np.testing.assert_allclose(policy(obs[3]), case.actions[3], atol=TOL)  # one observation


@pytest.mark.parametrize("name", CASES)
def test_onnx_export_acts_as_the_jax_policy(cases: dict[str, Case], obs: np.ndarray, name: str, tmp_path: Path) -> None:
    case = cases[name]
    path, description = export(case.dir, "onnx", tmp_path / "policy.onnx")
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    outputs = session.run(None, {"obs": obs})
    np.testing.assert_allclose(outputs[0], case.actions, atol=TOL)
    meta = json.loads(description.read_text())
    assert meta["action"] == {"shape": [3], "dtype": "float32", "low": [-2.0, -1.0, 0.0], "high": [2.0, 1.0, 0.5]}
    assert meta["observation"] == {"shape": [11], "dtype": "float32"}
    assert meta["rescaling"]["scale"] == [2.0, 1.0, 0.25] and meta["rescaling"]["offset"] == [0.0, 0.0, 0.25]
    assert meta["algo"] == case.cfg.algo and meta["step"] == 123
    assert [o.name for o in session.get_outputs()] == list(meta["onnx"]["outputs"])
    if name in ("dpsac", "dpsac-max-logp"):  # the selection is in the graph, and its choice comes out
        np.testing.assert_array_equal(outputs[1], selected(case, obs))
    else:
        assert len(outputs) == 1


def test_one_member_of_dpsac_exports_alone(cases: dict[str, Case], obs: np.ndarray, tmp_path: Path) -> None:
    """--member 2 of a selecting DP-SAC run acts as the same run evaluated with --eval-policy 2 would."""
    case, fixed = cases["dpsac"], cases["dpsac-eval-2"]
    path, _ = export(case.dir, "onnx", tmp_path / "m2.onnx", member=2)
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    only_2 = np.asarray(jax.jit(fixed.agent.greedy)(case.params, obs))  # the fixed rule on case's weights
    low, high = np.asarray(SPACES.act_low), np.asarray(SPACES.act_high)
    np.testing.assert_allclose(session.run(None, {"obs": obs})[0], low + (only_2 + 1) * 0.5 * (high - low), atol=TOL)
    with pytest.raises(ConfigError, match=r"member=3 is invalid: this policy has members 1\.\.2"):
        export(case.dir, "onnx", tmp_path / "m3.onnx", member=3)


@pytest.mark.parametrize("name", ["dpsac", "td3"])
def test_safetensors_export_is_a_self_contained_policy(
    cases: dict[str, Case], obs: np.ndarray, name: str, tmp_path: Path
) -> None:
    case = cases[name]
    path, description = export(case.dir, "safetensors", tmp_path / "hopper.safetensors")
    assert description == tmp_path / "hopper.json"
    np.testing.assert_allclose(load_policy(path)(obs), case.actions, atol=TOL)
    np.testing.assert_allclose(load_policy(description)(obs), case.actions, atol=TOL)
    description.unlink()  # the file alone still carries its description in its header
    np.testing.assert_allclose(load_policy(path)(obs), case.actions, atol=TOL)


def test_load_policy_needs_no_jax(cases: dict[str, Case], tmp_path: Path) -> None:
    """Deploying a policy takes numpy (and safetensors) only: a fresh interpreter never imports JAX."""
    exported, _ = export(cases["dpsac"].dir, "safetensors", tmp_path / "p.safetensors")
    code = (
        "import sys, numpy as np\n"
        "import dpsac.policy\n"
        "for src in sys.argv[1:]:\n"
        "    policy = dpsac.policy.load_policy(src)\n"
        "    a = policy(np.zeros((2, 11), np.float32))\n"
        "    assert a.shape == (2, 3), a.shape\n"
        "jax = sorted(m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'jaxlib')))\n"
        "assert not jax, jax\n"
        "print('ok')\n"
    )
    sources = [str(cases[n].dir) for n in ("dpsac", "sac", "td3")] + [str(exported)]
    out = subprocess.run(
        [sys.executable, "-c", code, *sources], capture_output=True, text=True, timeout=120, cwd=tmp_path
    )
    assert out.returncode == 0 and out.stdout.strip() == "ok", out.stderr


def test_export_command(cases: dict[str, Case], tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "hopper.onnx"
    assert main(["export", str(cases["sac"].dir), "--format", "onnx", "--out", str(out)]) == 0
    assert capsys.readouterr().out.split() == [str(out), str(tmp_path / "hopper.json")]
    assert out.stat().st_size > 0
    assert main(["export", str(cases["sac"].dir), "--format", "safetensors", "--out", str(out)]) == 2
    assert "must end in .safetensors" in capsys.readouterr().err
    assert main(["export", str(tmp_path / "nowhere"), "--out", str(out)]) == 2
    assert "does not exist" in capsys.readouterr().err
