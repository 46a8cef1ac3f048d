"""Runs survive kills, corrupt files, full disks and divergence; checkpoints cannot run code."""

from __future__ import annotations

import json
import logging
import os
import resource
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dpsac import Config, ConfigError, train
from dpsac.runs import CheckpointWriteError, load_checkpoint, save_checkpoint
from dpsac.train import DivergenceError

from helpers import TINY, read_rows, without

TOY: dict[str, Any] = dict(env="toy_envs:PointEnv", total_steps=600, **TINY)
TESTS = Path(__file__).parent


def toy(out: Path, **overrides: Any) -> Config:
    return Config(algo="dpsac", out=str(out), **{**TOY, **overrides})


def steps(path: Path) -> list[int]:
    return [int(r["step"]) for r in read_rows(path)]


def test_resume_restores_everything_but_the_episode_exactly(tmp_path: Path) -> None:
    """Two resumes of one checkpoint give the same eval.csv: networks, optimizers, temperature, buffer,
    generators and counters all come back exactly (only the interrupted episode is started afresh)."""
    d = train(toy(tmp_path / "a", total_steps=300), progress=False)
    twin = tmp_path / "b" / d.relative_to(tmp_path / "a")
    shutil.copytree(d, twin)
    for root in ("a", "b"):
        train(toy(tmp_path / root), resume=True, progress=False)
    assert steps(d / "eval.csv") == [100, 200, 300, 400, 500, 600]
    assert without(read_rows(d / "eval.csv"), "wall_time") == without(read_rows(twin / "eval.csv"), "wall_time")


def _kill_after_checkpoint(
    cmd: list[str], run_dir: Path, step: int, sig: int, group: bool = False
) -> subprocess.CompletedProcess[str]:
    """Run ``cmd``, send ``sig`` once its checkpoint reaches ``step``; ``group``: to its whole process group, as a
    terminal's Ctrl-C does."""
    proc = subprocess.Popen(
        cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, cwd=TESTS, start_new_session=group
    )
    deadline = time.time() + 120
    meta = run_dir / "checkpoint" / "meta.json"
    while time.time() < deadline:
        if meta.exists() and json.loads(meta.read_text())["meta"]["step"] >= step:
            break
        if proc.poll() is not None:
            pytest.fail(f"the run ended before step {step}: {proc.communicate()}")
        time.sleep(0.05)
    if group:
        os.killpg(proc.pid, sig)
    else:
        proc.send_signal(sig)
    out, err = proc.communicate(timeout=120)
    return subprocess.CompletedProcess(cmd, proc.returncode, out, err)


def _train_cmd(out: Path, *extra: str) -> list[str]:
    flags = [
        "--env",
        "Hopper-v5",
        "--total-steps",
        "1500",
        "--exploration-steps",
        "200",
        "--batch-size",
        "64",
        "--hidden",
        "32",
        "32",
        "--eval-every",
        "250",
        "--eval-episodes",
        "1",
        "--log-every",
        "100",
        "--checkpoint-every",
        "250",
        "--out",
        str(out),
        "--no-progress",
        "-q",
    ]
    return [sys.executable, "-m", "dpsac.cli", "train", *flags, *extra]


@pytest.mark.slow  # three real processes, each its own compile: in CI's slow step, to keep the fast suite fast
def test_sigkill_then_resume_loses_and_duplicates_no_row(tmp_path: Path) -> None:
    run_dir = tmp_path / "Hopper-v5" / "dpsac" / "seed_0"
    killed = _kill_after_checkpoint(_train_cmd(tmp_path), run_dir, 500, signal.SIGKILL)
    assert killed.returncode == -signal.SIGKILL
    assert json.loads((run_dir / "status.json").read_text())["state"] == "running"  # it never knew
    done = subprocess.run(_train_cmd(tmp_path, "--resume"), capture_output=True, text=True, timeout=300, cwd=TESTS)
    assert done.returncode == 0, done.stderr
    assert steps(run_dir / "eval.csv") == list(range(250, 1501, 250))
    assert steps(run_dir / "progress.csv") == list(range(100, 1501, 100))
    assert (run_dir / "eval.csv").read_text().endswith("\n")
    assert json.loads((run_dir / "status.json").read_text())["state"] == "done"


@pytest.mark.slow  # two real processes: in CI's slow step
@pytest.mark.parametrize("impl", ["dpsac", "sb3"])  # Stable-Baselines3's runs checkpoint and resume as ours do
def test_sigterm_checkpoints_and_stops_cleanly(tmp_path: Path, impl: str) -> None:
    label, which = ("dpsac", ()) if impl == "dpsac" else ("sb3-sac", ("--impl", "sb3", "--algo", "sac"))
    run_dir = tmp_path / "Hopper-v5" / label / "seed_0"
    stopped = _kill_after_checkpoint(_train_cmd(tmp_path, *which), run_dir, 250, signal.SIGTERM)
    assert stopped.returncode == 128 + signal.SIGTERM, stopped.stderr
    last = stopped.stderr.strip().splitlines()[-1]
    assert last.startswith("dpsac: SIGTERM at step ") and last.endswith("--resume"), last
    at = int(last.split("step ")[1].split(":")[0])
    assert json.loads((run_dir / "checkpoint" / "meta.json").read_text())["meta"]["step"] == at
    assert json.loads((run_dir / "status.json").read_text())["state"] == "interrupted"
    done = subprocess.run(
        _train_cmd(tmp_path, *which, "--resume"), capture_output=True, text=True, timeout=300, cwd=TESTS
    )
    assert done.returncode == 0, done.stderr
    assert steps(run_dir / "eval.csv") == list(range(250, 1501, 250))  # none lost, none twice
    assert json.loads((run_dir / "status.json").read_text())["state"] == "done"


@pytest.mark.slow  # two real processes, and a task process each
def test_ctrl_c_to_the_process_group_of_a_run_with_task_processes_checkpoints_and_resumes(tmp_path: Path) -> None:
    """--env-processes: the Ctrl-C that reaches the task's process too is answered by the trainer alone, which
    finishes its step, checkpoints and stops as without task processes."""
    run_dir = tmp_path / "Hopper-v5" / "dpsac" / "seed_0"
    cmd = _train_cmd(tmp_path, "--env-processes")
    stopped = _kill_after_checkpoint(cmd, run_dir, 250, signal.SIGINT, group=True)
    assert stopped.returncode == 130, stopped.stderr
    assert "Traceback" not in stopped.stderr  # the task's process ignored it: no KeyboardInterrupt there
    assert json.loads((run_dir / "status.json").read_text())["state"] == "interrupted"
    done = subprocess.run([*cmd, "--resume"], capture_output=True, text=True, timeout=300, cwd=TESTS)
    assert done.returncode == 0, done.stderr
    assert steps(run_dir / "eval.csv") == list(range(250, 1501, 250))


def _truncate(p: Path) -> None:
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])


def _zero(p: Path) -> None:
    p.write_bytes(bytes(p.stat().st_size))


def _flip_a_bit(p: Path) -> None:
    data = bytearray(p.read_bytes())
    data[len(data) // 2] ^= 0x10
    p.write_bytes(bytes(data))


@pytest.mark.parametrize("damage", [_truncate, _zero, _flip_a_bit], ids=["truncated", "zeroed", "bit-flipped"])
def test_a_corrupt_checkpoint_falls_back_to_the_previous_one(
    damage: Any, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    d = train(toy(tmp_path, total_steps=300), progress=False)
    damage(d / "checkpoint" / "state.safetensors")
    with caplog.at_level(logging.WARNING, logger="dpsac"):
        _, meta = load_checkpoint(d)
    assert meta["step"] == 200
    assert "does not match its checksum" in caplog.text and "resuming from checkpoint.prev at step 200" in caplog.text
    train(toy(tmp_path, total_steps=400), resume=True, progress=False)
    assert steps(d / "eval.csv") == [100, 200, 300, 400]  # the row of step 300 was trained again, not kept twice


def test_no_valid_checkpoint_is_one_clear_error(tmp_path: Path) -> None:
    d = train(toy(tmp_path, total_steps=200), progress=False)
    _flip_a_bit(d / "checkpoint" / "state.safetensors")
    (d / "checkpoint.prev" / "meta.json").write_text("{not json")
    with pytest.raises(ConfigError, match=r"no valid checkpoint in .*checkpoint: .*checksum.*checkpoint.prev"):
        train(toy(tmp_path, total_steps=300), resume=True, progress=False)


def test_a_pickle_payload_is_never_run(tmp_path: Path) -> None:
    """A checkpoint whose array file is a pickle that would run code: loading fails, the code does not run."""
    import hashlib
    import pickle

    d = train(toy(tmp_path, total_steps=100), progress=False)
    marker = tmp_path / "pwned"

    class Payload:
        def __reduce__(self) -> tuple[Any, tuple[str]]:
            return (os.system, (f"touch {marker}",))

    state = d / "checkpoint" / "state.safetensors"
    state.write_bytes(pickle.dumps(Payload()))
    meta_path = d / "checkpoint" / "meta.json"
    envelope = json.loads(meta_path.read_text())
    envelope["sha256_state"] = hashlib.sha256(state.read_bytes()).hexdigest()  # even with a matching checksum
    meta_path.write_text(json.dumps(envelope))
    shutil.rmtree(d / "checkpoint.prev", ignore_errors=True)
    with pytest.raises(ConfigError, match="no valid checkpoint"):
        train(toy(tmp_path, total_steps=200), resume=True, progress=False)
    assert not marker.exists()
    src = Path(__file__).parents[1] / "src" / "dpsac"
    for path in src.rglob("*.py"):
        text = path.read_text()
        assert "import pickle" not in text and "allow_pickle=True" not in text, path


def test_a_full_disk_leaves_the_previous_checkpoint_intact(tmp_path: Path) -> None:
    d = train(toy(tmp_path, total_steps=200), progress=False)
    before = (d / "checkpoint" / "state.safetensors").read_bytes()
    big = {"agent.x": np.ones(4_000_000, np.float32)}  # 16 MB, over the limit below
    old_handler = signal.signal(signal.SIGXFSZ, signal.SIG_IGN)  # an oversized write fails with EFBIG instead
    soft, hard = resource.getrlimit(resource.RLIMIT_FSIZE)
    resource.setrlimit(resource.RLIMIT_FSIZE, (1_000_000, hard))
    try:
        with pytest.raises(
            CheckpointWriteError, match=r"step 999.* free on its disk\); the previous checkpoint is intact"
        ):
            save_checkpoint(d, big, {"step": 999})
    finally:
        resource.setrlimit(resource.RLIMIT_FSIZE, (soft, hard))
        signal.signal(signal.SIGXFSZ, old_handler)
    assert (d / "checkpoint" / "state.safetensors").read_bytes() == before
    assert not (d / "checkpoint.tmp").exists()
    assert load_checkpoint(d)[1]["step"] == 200


def test_divergence_stops_cleanly_with_a_diagnostic(tmp_path: Path) -> None:
    cfg = toy(tmp_path, env="toy_envs:NaNRewardEnv", total_steps=400)
    with pytest.raises(DivergenceError, match=r"diverged at step 1\d\d: action, critic_loss"):
        train(cfg, progress=False)
    d = tmp_path / "toy_envs_NaNRewardEnv" / "dpsac" / "seed_0"
    diag = json.loads((d / "divergence.json").read_text())
    assert 150 < diag["step"] < 200 and diag["non_finite"][:2] == ["action", "critic_loss"]
    assert diag["metrics"]["critic_loss"] == "nan"
    assert json.loads((d / "status.json").read_text())["state"] == "diverged"
    assert load_checkpoint(d)[1]["step"] == 100  # the last good checkpoint is kept
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "dpsac.cli",
            "train",
            "--env",
            "toy_envs:NaNRewardEnv",
            "--total-steps",
            "400",
            "--exploration-steps",
            "100",
            "--batch-size",
            "32",
            "--hidden",
            "16",
            "16",
            "--log-every",
            "50",
            "--out",
            str(tmp_path / "cli"),
            "-q",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=TESTS,
    )
    assert proc.returncode == 3
    # beside the toy task's own line at the start (its state cannot be saved), the one line of the divergence
    err = [ln for ln in proc.stderr.strip().splitlines() if "starts a fresh episode where it stopped" not in ln]
    assert len(err) == 1 and err[0].startswith("dpsac: run diverged at step 1"), proc.stderr


def test_resume_without_a_checkpoint_starts_again(tmp_path: Path) -> None:
    d = train(toy(tmp_path, total_steps=100, checkpoint_every=1000), progress=False)
    shutil.rmtree(d / "checkpoint")
    shutil.rmtree(d / "checkpoint.prev", ignore_errors=True)
    train(toy(tmp_path, total_steps=200, checkpoint_every=1000), resume=True, progress=False)
    assert steps(d / "eval.csv") == [100, 200]


@pytest.mark.slow
def test_the_kill_campaign_subset() -> None:
    """The campaign of scripts/kill_campaign.py, cut down for CI: a few kills of a run and of a 2-run sweep."""
    import re

    script = Path(__file__).parents[1] / "scripts" / "kill_campaign.py"
    proc = subprocess.run(
        [sys.executable, str(script), "--kills", "3", "--sweep-kills", "2", "--steps", "2000", "--seed", "1"],
        capture_output=True,
        text=True,
        timeout=900,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    for title in ("single run", "2-run sweep"):
        line = next(ln for ln in proc.stdout.splitlines() if ln.startswith(title))
        counts: dict[str, str] = dict(re.findall(r"([a-z][a-z ]*?) (\d+)", line.split(": ", 1)[1]))
        assert int(counts["kills"]) >= 1 and counts["kills"] == counts["resumes"], line
        assert counts["rows lost"] == "0" and counts["rows duplicated"] == "0", line
        assert int(counts["rows compared with the run never killed"]) > 0 and counts["rows that differ"] == "0", line
