"""Integration: real short MuJoCo runs leave complete run directories, reproduce, resume and evaluate."""

from __future__ import annotations

import hashlib
import json
import math
import shutil
import sys
from pathlib import Path

import numpy as np
import pytest
from safetensors.numpy import load_file

from dpsac import Config, ConfigError, load_policy, train
from dpsac.runs import CPU_ISA, LOCK_FILE
from dpsac.train import EVAL_COLUMNS

from helpers import SHORT, dpsac_eval, read_rows, short_run, without

ALGOS = ["dpsac", "sac", "td3"]


@pytest.fixture(scope="module")
def runs_root(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One 2,000-step Hopper-v5 run per algorithm, shared by the checks below."""
    root = tmp_path_factory.mktemp("runs")
    for algo in ALGOS:
        short_run(root, algo)
    return root


def run_dir(root: Path, algo: str, seed: int = 0) -> Path:
    return root / "Hopper-v5" / algo / f"seed_{seed}"


@pytest.mark.parametrize("algo", ALGOS)
def test_run_directory_is_complete(runs_root: Path, algo: str) -> None:
    d = run_dir(runs_root, algo)
    names = {p.name for p in d.iterdir()}
    assert {
        "config.json",
        "eval.csv",
        "progress.csv",
        "status.json",
        "checkpoint",
        "policy.safetensors",
        "policy.json",
    } <= names
    assert any(n.startswith("events.out.tfevents") for n in names)
    assert not any(n.endswith(".tmp") for n in names), names
    prev = json.loads((d / "checkpoint.prev" / "meta.json").read_text())["meta"]
    assert prev["step"] == 1_000  # the generation before the last, kept as a fallback

    cfg = json.loads((d / "config.json").read_text())
    assert cfg["config"]["algo"] == algo and cfg["config"]["seed"] == 0
    assert cfg["config"]["exploration_steps"] == 1_000  # Hopper's Table 1 preset, resolved
    assert cfg["config"]["n_policies"] == (2 if algo == "dpsac" else 1)
    assert cfg["derived"]["target_entropy"] == -3 and cfg["derived"]["polyak"] == pytest.approx(0.995)
    assert cfg["versions"]["jax"] and cfg["versions"]["mujoco"] and cfg["versions"]["dpsac"]
    assert cfg["hardware"]["cpu_count"] >= 1 and cfg["hardware"]["jax_backend"] == "cpu"
    # the instruction sets XLA compiles for, as the CPU lists them, and the lock the environment holds
    flags = next(ln for ln in Path("/proc/cpuinfo").read_text().splitlines() if ln.startswith("flags")).split()
    assert cfg["hardware"]["cpu_isa"] == [f for f in CPU_ISA if f in flags] and cfg["hardware"]["accelerators"] == []
    lock_text = (Path(sys.prefix) / LOCK_FILE).read_text()
    assert cfg["lock"]["sha256"] == hashlib.sha256(lock_text.encode()).hexdigest()
    assert cfg["lock"]["differences"] == {} and cfg["lock"]["header"].startswith("# dpsac's development lock")
    assert "git_commit" in cfg and isinstance(cfg["command"], list)
    assert Config.from_dict(cfg["config"]).algo == algo  # the saved config loads back

    evals = read_rows(d / "eval.csv")
    assert list(evals[0]) == EVAL_COLUMNS
    assert [int(r["step"]) for r in evals] == [1_000, 2_000]
    for r in evals:
        returns = [float(x) for x in r["returns"].split()]
        lengths = [int(x) for x in r["lengths"].split()]
        assert len(returns) == len(lengths) == 2
        assert float(r["return_mean"]) == pytest.approx(np.mean(returns))
        assert float(r["return_std"]) == pytest.approx(np.std(returns))
        assert all(1 <= n <= 1_000 for n in lengths)

    progress = read_rows(d / "progress.csv")
    assert [int(r["step"]) for r in progress] == [500, 1_000, 1_500, 2_000]
    learned = progress[-1]
    assert int(learned["updates"]) == 500 and float(learned["sps"]) > 0
    assert math.isfinite(float(learned["critic_loss"])) and math.isfinite(float(learned["q"]))
    if algo != "td3":
        assert 0 < float(learned["alpha"]) < 0.2  # learned down from 0.2: Hopper's early entropy is above -3
        k = 2 if algo == "dpsac" else 1
        selected = [float(learned[f"selected_{i + 1}"]) for i in range(k)]
        assert sum(selected) == pytest.approx(1.0)
        assert all(math.isfinite(float(learned[f"logp_{i + 1}"])) for i in range(k))
    assert progress[0]["critic_loss"] == ""  # no updates during the warm-up

    status = json.loads((d / "status.json").read_text())
    assert status["state"] == "done" and status["step"] == 2_000 and status["compile_s"] > 0
    # the warm-up's last step (1,000) updates, and every step after it: as many as progress.csv counts
    assert status["steps_with_updates"] == 1_001 == sum(int(r["updates"]) for r in progress)

    meta = json.loads((d / "checkpoint" / "meta.json").read_text())["meta"]
    assert meta["step"] == 2_000 and meta["buffer"]["size"] == 2_000
    arrays = load_file(str(d / "checkpoint" / "state.safetensors"))
    assert arrays["buffer.obs"].shape == (2_000, 11)
    assert any(k.startswith("agent") and "opt" in k for k in arrays)  # optimizer states are saved


@pytest.mark.parametrize("algo", ALGOS)
def test_final_policy_runs_with_numpy(runs_root: Path, algo: str) -> None:
    policy = load_policy(run_dir(runs_root, algo))
    obs = np.random.default_rng(0).normal(size=(5, 11)).astype(np.float32)
    act = policy(obs)
    assert act.shape == (5, 3) and act.dtype == np.float32
    assert np.all(act >= -1.0) and np.all(act <= 1.0)
    assert policy(obs[0]).shape == (3,)


def test_same_seed_gives_identical_eval_csv(runs_root: Path, tmp_path: Path) -> None:
    again = short_run(tmp_path, "dpsac")
    first = read_rows(run_dir(runs_root, "dpsac") / "eval.csv")
    second = read_rows(again / "eval.csv")
    assert without(first, "wall_time") == without(second, "wall_time")  # every number but the clock
    assert without(read_rows(run_dir(runs_root, "dpsac") / "progress.csv"), "wall_time", "sps") == without(
        read_rows(again / "progress.csv"), "wall_time", "sps"
    )


def test_bias_diagnostic_never_changes_training(runs_root: Path, tmp_path: Path) -> None:
    """The diagnostic's episodes run on the evaluation task with their own seeds and key: with it on, every
    evaluation return and every training figure is what it is without it."""
    from dpsac import bias

    probed = short_run(tmp_path, "dpsac", bias_episodes=1)
    plain = read_rows(run_dir(runs_root, "dpsac") / "eval.csv")
    rows = read_rows(probed / "eval.csv")
    assert list(rows[0]) == EVAL_COLUMNS + bias.columns(2)
    assert without(rows, "wall_time", *bias.columns(2)) == without(plain, "wall_time")
    assert without(read_rows(probed / "progress.csv"), "wall_time", "sps") == without(
        read_rows(run_dir(runs_root, "dpsac") / "progress.csv"), "wall_time", "sps"
    )
    for r in rows:  # real figures from a real task: finite, the members' shares summing to 1
        assert all(math.isfinite(float(r[c])) for c in bias.columns(2)), r
        assert float(r["bias_selected_1"]) + float(r["bias_selected_2"]) == pytest.approx(1.0)
        assert int(r["bias_steps"]) > 0


def test_a_run_with_its_buffer_on_the_device_gives_the_host_buffers_results(runs_root: Path, tmp_path: Path) -> None:
    """Insertion and sampling inside the jitted step (buffer_device=device) write the same slots and gather the
    same minibatches as the host buffer: every number of eval.csv and progress.csv is the same."""
    device = short_run(tmp_path, "dpsac", buffer_device="device")
    host = run_dir(runs_root, "dpsac")
    assert without(read_rows(device / "eval.csv"), "wall_time") == without(read_rows(host / "eval.csv"), "wall_time")
    assert without(read_rows(device / "progress.csv"), "wall_time", "sps") == without(
        read_rows(host / "progress.csv"), "wall_time", "sps"
    )


def test_another_seed_differs(runs_root: Path, tmp_path: Path) -> None:
    # the first evaluation, at the end of the warm-up, already differs: other initial weights, other episodes
    other = short_run(tmp_path, "dpsac", seed=1, total_steps=1_000)
    assert (
        read_rows(other / "eval.csv")[0]["returns"] != read_rows(run_dir(runs_root, "dpsac") / "eval.csv")[0]["returns"]
    )


def test_dpsac_eval_command(runs_root: Path) -> None:
    d = run_dir(runs_root, "dpsac")
    result = dpsac_eval(d, 2)
    assert result["episodes"] == 2 and len(result["returns"]) == 2 and result["step"] == 2_000
    # the same initial states as the run's own evaluations: the numpy policy reproduces the final evaluation
    last = read_rows(d / "eval.csv")[-1]
    assert result["return_mean"] == pytest.approx(float(last["return_mean"]), rel=1e-3)


def test_existing_run_directory_is_refused(runs_root: Path) -> None:
    d = run_dir(runs_root, "sac")
    before = (d / "eval.csv").read_bytes()
    with pytest.raises(ConfigError, match=r"--resume.*--overwrite"):
        short_run(runs_root, "sac")
    assert (d / "eval.csv").read_bytes() == before


def test_resume_continues_from_the_checkpoint(runs_root: Path, tmp_path: Path) -> None:
    d = tmp_path / run_dir(runs_root, "sac").relative_to(runs_root)  # a copy: the shared run stays as it was
    shutil.copytree(run_dir(runs_root, "sac"), d)
    train(Config(algo="sac", out=str(tmp_path), **{**SHORT, "total_steps": 3_000}), resume=True, progress=False)
    assert [int(r["step"]) for r in read_rows(d / "eval.csv")] == [1_000, 2_000, 3_000]
    assert [int(r["step"]) for r in read_rows(d / "progress.csv")] == [500, 1_000, 1_500, 2_000, 2_500, 3_000]
    meta = json.loads((d / "checkpoint" / "meta.json").read_text())["meta"]
    assert meta["step"] == 3_000 and meta["buffer"]["size"] == 3_000


def test_resume_refuses_a_different_config(tmp_path: Path) -> None:
    short_run(tmp_path, "sac", total_steps=1_000)
    with pytest.raises(ConfigError, match=r"differs from this command in \['gamma'\]"):
        train(Config(algo="sac", out=str(tmp_path), **{**SHORT, "gamma": 0.9}), resume=True, progress=False)


def test_overwrite_starts_again(tmp_path: Path) -> None:
    d = short_run(tmp_path, "td3", total_steps=1_000)
    (d / "stray.txt").write_text("from the old run")
    train(Config(algo="td3", out=str(tmp_path), **{**SHORT, "total_steps": 1_000}), overwrite=True, progress=False)
    assert not (d / "stray.txt").exists()
    assert [int(r["step"]) for r in read_rows(d / "eval.csv")] == [1_000]
