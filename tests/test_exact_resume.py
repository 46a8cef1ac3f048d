"""A run that is killed and resumed is the run that was never stopped: every row of eval.csv and progress.csv
but the clocks, for SAC, DP-SAC, TD3 and a population, killed inside episodes and inside the warm-up."""

from __future__ import annotations

import hashlib
import json
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from dpsac import Config, train

from helpers import TINY, read_rows, without

TESTS = Path(__file__).parent
CLOCKS = ("wall_time", "sps")
TOTAL, WARMUP = 1500, 300
FLAGS = ["--env", "Hopper-v5", "--total-steps", str(TOTAL), "--exploration-steps", str(WARMUP), "--batch-size", "32"]
FLAGS += ["--hidden", "32", "32", "--eval-every", "250", "--eval-episodes", "2", "--log-every", "50"]
FLAGS += ["--checkpoint-every", "100", "--threads", "1", "--no-progress", "-q"]
# (signal, the checkpoint step to wait for): the first SIGKILL lands in the warm-up, the others in learning; a
# SIGTERM checkpoints wherever its step is, a SIGKILL goes back to the last periodic checkpoint
KILLS = [
    (signal.SIGKILL, 100),
    (signal.SIGTERM, 400),
    (signal.SIGKILL, 600),
    (signal.SIGTERM, 800),
    (signal.SIGKILL, 1000),
    (signal.SIGTERM, 1200),
]
CASES = {
    "sac": ["--algo", "sac"],
    "dpsac": ["--algo", "dpsac"],
    "td3": ["--algo", "td3"],
    "population": ["--algo", "dpsac", "--seeds", "0", "1"],
}


def _cmd(out: Path, extra: list[str]) -> list[str]:
    return [sys.executable, "-m", "dpsac.cli", "train", *FLAGS, *extra, "--out", str(out)]


def _checkpoint(run_dir: Path) -> dict[str, Any]:
    meta: dict[str, Any] = json.loads((run_dir / "checkpoint" / "meta.json").read_text())["meta"]
    return meta


def _kill_at(cmd: list[str], run_dir: Path, sig: int, step: int) -> None:
    """Run ``cmd`` until its checkpoint reaches ``step``, then send ``sig``."""
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, cwd=TESTS)
    deadline = time.time() + 300
    while time.time() < deadline:
        try:
            if _checkpoint(run_dir)["step"] >= step:
                break
        except (OSError, ValueError, KeyError):  # none yet, or being replaced
            pass
        if proc.poll() is not None:
            pytest.fail(f"the run ended before its checkpoint reached {step}: {proc.communicate()[1]}")
        time.sleep(0.02)
    proc.send_signal(sig)
    err = proc.communicate(timeout=300)[1]
    assert proc.returncode == (-sig if sig == signal.SIGKILL else 128 + sig), err


@pytest.mark.slow  # 7 processes a case, each its own start: in CI's slow step
@pytest.mark.parametrize("case", list(CASES))
def test_killed_and_resumed_is_the_uninterrupted_run(tmp_path: Path, case: str) -> None:
    extra = CASES[case]
    label = "dpsac" if case == "population" else case
    seeds = [0, 1] if case == "population" else [0]
    done = subprocess.run(_cmd(tmp_path / "whole", extra), capture_output=True, text=True, timeout=600, cwd=TESTS)
    assert done.returncode == 0, done.stderr
    out = tmp_path / "killed"
    run_dir = out / "Hopper-v5" / label / "seed_0"
    resumed_at = []
    for n, (sig, step) in enumerate(KILLS):
        _kill_at(_cmd(out, extra + (["--resume"] if n else [])), run_dir, sig, step)
        resumed_at.append(_checkpoint(run_dir))
    last = subprocess.run(_cmd(out, [*extra, "--resume"]), capture_output=True, text=True, timeout=600, cwd=TESTS)
    assert last.returncode == 0, last.stderr
    assert "fresh episode" not in last.stderr, last.stderr
    # where the resumes went on from: inside the warm-up once, inside an episode nearly always (a checkpoint may
    # fall on the step a short episode ended at), by both signals
    assert resumed_at[0]["step"] < WARMUP, resumed_at[0]["step"]
    inside = [(sig, m["episode_state"]["ep_length"] > 0) for (sig, _), m in zip(KILLS, resumed_at, strict=True)]
    assert sum(i for _, i in inside) >= 4 and {s for s, i in inside if i} == {signal.SIGKILL, signal.SIGTERM}, inside
    for seed in seeds:
        for name in ("eval.csv", "progress.csv"):
            whole = read_rows(tmp_path / "whole" / "Hopper-v5" / label / f"seed_{seed}" / name)
            killed = read_rows(out / "Hopper-v5" / label / f"seed_{seed}" / name)
            assert len(whole) == (TOTAL // 250 if name == "eval.csv" else TOTAL // 50)
            assert without(killed, *CLOCKS) == without(whole, *CLOCKS), (seed, name)
    config = json.loads((run_dir / "config.json").read_text())
    assert config["derived"]["resume"] == "exact"


SMALL: dict[str, Any] = dict(total_steps=400, **TINY)


def test_a_task_whose_state_cannot_be_saved_resumes_in_a_fresh_episode(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cfg = Config(algo="sac", env="Pendulum-v1", out=str(tmp_path), **{**SMALL, "total_steps": 300})
    with caplog.at_level("WARNING", logger="dpsac"):
        run_dir = train(cfg, progress=False)
    assert "a resume of this run starts a fresh episode where it stopped: PendulumEnv is not" in caplog.text
    derived = json.loads((run_dir / "config.json").read_text())["derived"]
    assert derived["resume"] == "fresh-episode" and "not a Gymnasium MuJoCo task" in derived["resume_why"]
    caplog.clear()
    with caplog.at_level("WARNING", logger="dpsac"):
        train(cfg.replace(total_steps=400), resume=True, progress=False)
    assert "resumes at step 300 in a fresh episode: PendulumEnv is not a Gymnasium MuJoCo task" in caplog.text
    assert [int(r["step"]) for r in read_rows(run_dir / "eval.csv")] == [100, 200, 300, 400]


def test_a_checkpoint_from_before_the_task_state_loads_and_resumes(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    import shutil

    fixture = TESTS / "fixtures" / "checkpoint-without-task-state"
    shutil.copytree(fixture, tmp_path / "runs")
    # the fixture's settings (made with dpsac at 1b214c2, see its config.json)
    made = {**SMALL, "eval_every": 200, "log_every": 100, "checkpoint_every": 200, "total_steps": 600}
    cfg = Config(algo="dpsac", env="Hopper-v5", out=str(tmp_path / "runs"), buffer_size=1000, threads=1, **made)
    with caplog.at_level("WARNING", logger="dpsac"):
        run_dir = train(cfg, resume=True, progress=False)
    assert "resumes at step 400 in a fresh episode: its checkpoint was written before dpsac saved" in caplog.text
    assert [int(r["step"]) for r in read_rows(run_dir / "eval.csv")] == [200, 400, 600]


def _rewrite_meta(ckpt: Path, change: Any) -> None:
    """Change a checkpoint's metadata and seal it again (its digest), as a foreign but intact file would be."""
    envelope = json.loads((ckpt / "meta.json").read_text())
    change(envelope["meta"])
    envelope["sha256_meta"] = hashlib.sha256(json.dumps(envelope["meta"], sort_keys=True).encode()).hexdigest()
    (ckpt / "meta.json").write_text(json.dumps(envelope))


def test_a_task_state_that_does_not_fit_falls_back_to_the_checkpoint_before(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    cfg = Config(algo="sac", env="Hopper-v5", out=str(tmp_path), **SMALL)
    run_dir = train(cfg.replace(total_steps=300), progress=False)
    _rewrite_meta(run_dir / "checkpoint", lambda m: m["episode_state"]["task"].update(task="Walker2dEnv"))
    with caplog.at_level("WARNING", logger="dpsac"):
        train(cfg, resume=True, progress=False)
    lines = [r.getMessage() for r in caplog.records if "does not fit" in r.getMessage()]
    assert len(lines) == 1 and "the task state in the checkpoint at step 300" in lines[0], caplog.text
    assert "the saved task state is 'Walker2dEnv'" in lines[0] and "step 200 instead" in lines[0]
    assert [int(r["step"]) for r in read_rows(run_dir / "eval.csv")] == [100, 200, 300, 400]
