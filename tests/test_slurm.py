"""`dpsac sweep --backend slurm` on a real one-node Slurm (scripts/slurm_local.sh): end to end, pre-empted and
requeued, cancelled and rerun, each with the rows lost and duplicated counted as the kill campaign counts them.

The cluster is started once for the module. Where it cannot be (not root, no apt-get), the tests are skipped with
the reason; under CI (CI=true, root, Debian) that is a failure instead, so that CI never passes them unrun.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from dpsac.cli import main
from dpsac.sweep.slurm import job_states

ROOT = Path(__file__).resolve().parent.parent
pytestmark = [pytest.mark.slow, pytest.mark.xdist_group("slurm")]  # one local cluster at a time

# Tiny but real Hopper-v5 runs: evaluations and checkpoints every 500 steps
TINY = [
    "--set", "exploration_steps=300", "--set", "eval_every=500", "--set", "checkpoint_every=500",
    "--set", "eval_episodes=1", "--set", "hidden=16,16", "--set", "batch_size=32", "--set", "log_every=500",
]  # fmt: skip
SLURM = ["--backend", "slurm", "--slurm-time", "10", "--slurm-mem", "2G"]
# The runs signalled after their first checkpoint (at step 500) must still be training when the signal comes:
# with every program cached, these tiny networks train at about 1,400 steps/s, so that 2,500 steps ended in
# under 2 s, before the cancelled test's second sweep command had started; 20,000 leave 10 s or more
SIGNALLED_TOTAL = 20_000


@pytest.fixture(scope="module")
def cluster() -> Iterator[Path]:
    # not under pytest's temporary directory: munged runs as its own user, who must reach its socket there
    d = Path(tempfile.mkdtemp(prefix="dpsac-slurm-"))
    d.chmod(0o755)
    got = subprocess.run(
        ["bash", str(ROOT / "scripts" / "slurm_local.sh"), "start", str(d)], capture_output=True, text=True, timeout=600
    )
    if got.returncode != 0:
        why = f"no local Slurm: {got.stderr.strip() or got.stdout.strip()}"
        if os.environ.get("CI") == "true":
            pytest.fail(why)
        pytest.skip(why)
    conf = str(d / "slurm.conf")
    old = os.environ.get("SLURM_CONF")
    os.environ["SLURM_CONF"] = conf  # for this process's sbatch and squeue, and so for the jobs
    try:
        yield d
    finally:
        subprocess.run(["bash", str(ROOT / "scripts" / "slurm_local.sh"), "stop", str(d)], timeout=120)
        shutil.rmtree(d, ignore_errors=True)
        if old is None:
            os.environ.pop("SLURM_CONF", None)
        else:
            os.environ["SLURM_CONF"] = old


def _sweep_cmd(out: Path, seeds: list[int], total: int, *extra: str) -> list[str]:
    seed_args = [str(s) for s in seeds]
    grid = ["--algos", "sac", "--envs", "Hopper-v5", "--seeds", *seed_args, "--out", str(out)]
    return [sys.executable, "-m", "dpsac.cli", "sweep", *grid, "--set", f"total_steps={total}", *TINY, *SLURM, *extra]


def _steps(path: Path) -> list[int]:
    lines = path.read_text().splitlines()[1:]
    return [int(float(line.split(",")[0])) for line in lines]


def _lost_and_duplicated(run_dir: Path, total: int) -> tuple[int, int]:
    got = _steps(run_dir / "eval.csv")
    expected = list(range(500, total + 1, 500))
    return len(set(expected) - set(got)), len(got) - len(set(got))


def _job_of(out: Path, run: str) -> str:
    return str(json.loads((out / "_sweep" / "slurm.json").read_text())[run])


def _wait_for(predicate: object, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():  # type: ignore[operator]
            return
        time.sleep(0.5)
    raise AssertionError(f"timed out waiting for {what}")


def _events(out: Path) -> list[dict[str, object]]:
    return [json.loads(x) for x in (out / "_sweep" / "events.jsonl").read_text().splitlines()]


def test_a_two_run_sweep_end_to_end(cluster: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "runs"
    done = subprocess.run(_sweep_cmd(out, [0, 1], 1000, "--wait"), capture_output=True, text=True, timeout=600)
    assert done.returncode == 0, done.stderr
    assert "2 trained to the end now" in done.stdout
    for seed in (0, 1):
        run_dir = out / "Hopper-v5" / "sac" / f"seed_{seed}"
        assert _lost_and_duplicated(run_dir, 1000) == (0, 0)
        assert json.loads((run_dir / "status.json").read_text())["state"] == "done"
    jobs = json.loads((out / "_sweep" / "slurm.json").read_text())
    assert set(jobs) == {"Hopper-v5/sac/seed_0", "Hopper-v5/sac/seed_1"}
    assert len({j.split("_")[0] for j in jobs.values()}) == 1  # one job array
    assert sorted(p.name for p in (out / "_sweep" / "logs").iterdir()) == [
        "Hopper-v5__sac__seed_0.log", "Hopper-v5__sac__seed_1.log", "slurm",
    ]  # fmt: skip
    assert main(["sweep", "--status", str(out)]) == 0
    status = capsys.readouterr().out
    assert "2 done" in status and status.count("slurm: ENDED (job ") == 2
    again = subprocess.run(_sweep_cmd(out, [0, 1], 1000), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0 and "2 already done (skipped)" in again.stdout  # nothing submitted again


def test_a_preempted_job_requeues_and_resumes(cluster: Path, tmp_path: Path) -> None:
    out, total = tmp_path / "runs", SIGNALLED_TOTAL
    run_dir = out / "Hopper-v5" / "sac" / "seed_0"
    sweep = subprocess.Popen(_sweep_cmd(out, [0], total, "--wait"), stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    _wait_for(lambda: (run_dir / "checkpoint" / "meta.json").exists(), 300, "the first checkpoint")
    job = _job_of(out, "Hopper-v5/sac/seed_0")
    # what Slurm sends before a time limit or a pre-emption (submitit's --signal): SIGUSR2
    subprocess.run(["scancel", "--signal=USR2", job], check=True, timeout=60)
    stdout, stderr = sweep.communicate(timeout=600)
    assert sweep.returncode == 0, stderr.decode()
    assert "trained to the end now" in stdout.decode()
    events = [e for e in _events(out) if e.get("run") == "Hopper-v5/sac/seed_0" or e["event"] == "requeue"]
    kinds = [(e["event"], e.get("mode"), e.get("signal")) for e in events if e["event"] != "submitted"]
    assert kinds == [
        ("start", "fresh", None), ("interrupted", None, "SIGUSR2"), ("requeue", None, None),
        ("start", "resume", None), ("done", None, None),
    ], kinds  # fmt: skip
    assert _lost_and_duplicated(run_dir, total) == (0, 0)
    assert json.loads((run_dir / "status.json").read_text())["state"] == "done"


def test_a_cancelled_job_resumes_when_the_sweep_is_run_again(cluster: Path, tmp_path: Path) -> None:
    out, total = tmp_path / "runs", SIGNALLED_TOTAL
    run_dir = out / "Hopper-v5" / "sac" / "seed_0"
    first = subprocess.run(_sweep_cmd(out, [0], total), capture_output=True, text=True, timeout=300)
    assert first.returncode == 0 and "1 submitted to Slurm" in first.stdout, first.stderr
    _wait_for(lambda: (run_dir / "checkpoint" / "meta.json").exists(), 300, "the first checkpoint")
    queued = subprocess.run(_sweep_cmd(out, [0], total), capture_output=True, text=True, timeout=300)
    assert "1 being trained by another process (or queued in Slurm)" in queued.stdout  # no second job for it
    job = _job_of(out, "Hopper-v5/sac/seed_0")
    subprocess.run(["scancel", job], check=True, timeout=60)
    _wait_for(lambda: json.loads((run_dir / "status.json").read_text())["state"] == "interrupted", 120, "the stop")
    _wait_for(lambda: not job_states([job]), 120, "the cancelled job to leave the queue")
    lost, _ = _lost_and_duplicated(run_dir, total)
    assert lost > 0  # it was stopped before the end, and
    again = subprocess.run(_sweep_cmd(out, [0], total, "--wait"), capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stderr  # ... the same command, run again, finishes it
    assert "1 trained to the end now" in again.stdout
    assert _lost_and_duplicated(run_dir, total) == (0, 0)
    starts = [e.get("mode") for e in _events(out) if e["event"] == "start"]
    assert starts == ["fresh", "resume"]


def test_an_unknown_partition_is_one_line_and_nothing_is_written(
    cluster: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs"
    argv = ["sweep", "--algos", "sac", "--envs", "Hopper-v5", "--seeds", "0", "--out", str(out)]
    assert main([*argv, "--backend", "slurm", "--slurm-partition", "nosuch"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and "slurm_partition='nosuch' is invalid: no such partition; this cluster has debug" in err
    assert not out.exists()
