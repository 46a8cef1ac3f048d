"""Output that cannot be written, and a full disk: one line naming the file, nothing half-written left behind.

Read-only directories and small disks are real: a read-only tmpfs (as root, whom permission bits do not stop)
or a directory without write permission (otherwise), and a 3 MiB tmpfs mounted by the test.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import struct
import subprocess
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
import pytest

from dpsac import Config
from dpsac.agents import resolve
from dpsac.cli import main
from dpsac.config import ConfigError
from dpsac.envs import make_env
from dpsac.report import make_report
from dpsac.runs.files import CSVLog, WriteError, atomic_write_bytes, overwrite_in_place
from dpsac.runs.trackers import EventFile
from toy_envs import PointEnv

from helpers import random_policy, read_rows, write_run

ROOT = os.geteuid() == 0
# test_reliability.py's toy runs, shorter: the same programs, compiled once for both files
TRAIN = [
    *("--total-steps", "300", "--exploration-steps", "100", "--batch-size", "32", "--hidden", "16", "16"),
    *("--eval-every", "100", "--eval-episodes", "1", "--log-every", "50", "--checkpoint-every", "100", "-q"),
]
REPORT = ["--no-figures", "--bootstrap-reps", "20"]  # what is checked is where it writes, not its statistics


def _mount_tmpfs(where: Path, options: str) -> None:
    if not ROOT or shutil.which("mount") is None:
        pytest.skip("mounting a tmpfs needs root and mount(8)")
    where.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(where)], capture_output=True, text=True)
    if proc.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {proc.stderr.strip()}")


def _unmount(where: Path) -> None:
    if subprocess.run(["umount", str(where)], capture_output=True).returncode != 0:
        subprocess.run(["umount", "-l", str(where)], capture_output=True)  # something still holds it open


@pytest.fixture
def read_only(tmp_path: Path) -> Iterator[Path]:
    """An empty directory nothing can be written into."""
    where = tmp_path / "read-only"
    if ROOT:
        _mount_tmpfs(where, "size=64k,ro")
        yield where
        _unmount(where)
    else:
        where.mkdir()
        where.chmod(0o555)
        yield where
        where.chmod(0o755)


@pytest.fixture
def disk(tmp_path: Path) -> Iterator[Path]:
    """A real 3 MiB disk (tmpfs)."""
    where = tmp_path / "disk"
    _mount_tmpfs(where, "size=3m")
    yield where
    _unmount(where)


def fill(disk: Path, leave: int = 0) -> Path:
    """Fill ``disk`` but for ``leave`` bytes with one file, which is returned: removing it frees the space."""
    filler = disk / "filler"
    with open(filler, "ab") as f:
        f.truncate(0)
        f.write(b"\0" * max(shutil.disk_usage(disk).free - leave, 0))
    assert shutil.disk_usage(disk).free == leave
    return filler


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A final policy of the toy task, with initial weights: what is checked here is where files go."""
    cfg = resolve(Config(algo="sac", env="toy_envs:PointEnv", hidden=(8, 8)))
    run_dir = tmp_path_factory.mktemp("toy")
    random_policy(run_dir, cfg, make_env(cfg.env)[1], seed=0)
    return run_dir


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("runs")
    for seed in (0, 1):
        write_run(root, "Hopper-v5", "sac", seed, [(1000, 10.0 + seed), (2000, 20.0 + seed)])
    return root


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


def leftovers(root: Path) -> list[Path]:
    """Temporary files and directories of atomic writes and checkpoints."""
    return [p for p in root.rglob("*") if p.name.endswith(".tmp") or ".tmp." in p.name]


def one_line(capsys: pytest.CaptureFixture[str], logged: bool = False) -> str:
    """stderr's one line; ``logged``: a training's own log lines (``[dpsac] ...``, warnings under -q) aside."""
    err = capsys.readouterr().err.strip()
    if logged:
        err = "\n".join(ln for ln in err.split("\n") if not ln.startswith("[dpsac] "))
    assert "\n" not in err and "Traceback" not in err, err
    assert err.startswith("dpsac: "), err
    return err


def run_cli(argv: Sequence[str | Path]) -> int:
    try:
        return main([str(a) for a in argv])
    except SystemExit as e:  # argparse's own errors
        return int(e.code or 0)


# --- output that cannot be written: refused before any work, exit status 2


@pytest.mark.parametrize(
    ("command", "name"),
    [
        (["eval", "{run}", "--env", "toy_envs:PointEnv", "--video", "{ro}/play.webm"], "video="),
        (["export", "{run}", "--out", "{ro}/policy.onnx"], "out="),
        (["export", "{run}", "--format", "safetensors", "--out", "{ro}/policy.safetensors"], "out="),
        (["report", "{runs}", *REPORT, "--out", "{ro}/report"], "out="),
        (["report", "{runs}", *REPORT, "--out", "{ro}/deep/report"], "out="),
    ],
    ids=["eval-video", "export-onnx", "export-safetensors", "report", "report-deep"],
)
def test_output_into_a_read_only_directory_is_one_line(
    command: list[str], name: str, read_only: Path, toy_run: Path, runs: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [a.format(run=toy_run, ro=read_only, runs=runs) for a in command]
    before = tree(toy_run)
    assert run_cli(argv) == 2
    err = one_line(capsys)
    assert name in err and f"{str(read_only)!r} is not a writable directory" in err, err
    assert list(read_only.iterdir()) == [] and tree(toy_run) == before


@pytest.mark.parametrize(
    ("command", "taken"),
    [
        (["export", "{run}", "--out", "{work}/adir.onnx"], "adir.onnx"),
        (["export", "{run}", "--out", "{work}/pair.onnx"], "pair.json"),  # where its JSON would go
        (["export", "{run}", "--format", "safetensors", "--out", "{work}/adir.safetensors"], "adir.safetensors"),
        (["eval", "{run}", "--env", "toy_envs:PointEnv", "--video", "{work}/adir.webm"], "adir.webm"),
    ],
    ids=["export-onnx", "export-json", "export-safetensors", "eval-video"],
)
def test_a_directory_where_a_file_is_meant_is_one_line(
    command: list[str], taken: str, tmp_path: Path, toy_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    work = tmp_path / "work"
    (work / taken).mkdir(parents=True)
    argv = [a.format(run=toy_run, work=work) for a in command]
    assert run_cli(argv) == 2
    err = one_line(capsys)
    assert f"{str(work / taken)!r}" in err and "is a directory" in err, err
    assert sorted(p.name for p in work.iterdir()) == [taken] and not any((work / taken).iterdir())


def test_a_report_of_runs_under_a_name_that_is_not_utf8(
    tmp_path: Path, runs: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """A runs directory named with an undecodable byte (train writes into such a name) reports as any other; its
    pages show the byte as \\xff, and summary.json gives back the very name."""
    odd = Path(os.fsdecode(bytes(tmp_path) + b"/runs\xff"))
    shutil.copytree(runs, odd)
    out = tmp_path / "report"
    assert run_cli(["report", odd, *REPORT, "--out", out]) == 0
    table = (out / "table.md").read_bytes().decode()  # UTF-8 throughout
    assert f"{os.fsencode(tmp_path).decode()}/runs\\xff" in table
    assert json.loads((out / "summary.json").read_text())["runs_dir"] == str(odd)
    assert leftovers(out) == []


def test_an_output_name_the_file_system_cannot_encode_is_one_line(tmp_path: Path, runs: Path) -> None:
    out = tmp_path / "report\ud800"  # a lone surrogate that no byte decodes to
    with pytest.raises(ConfigError, match=r"out=.* is invalid: the file system cannot encode its name"):
        make_report(runs, out)
    assert list(tmp_path.iterdir()) == []


# --- a full disk: one line naming the file and the free space


def test_an_export_onto_a_full_disk_is_one_line(disk: Path, toy_run: Path, capsys: pytest.CaptureFixture[str]) -> None:
    filler = fill(disk)
    assert run_cli(["export", toy_run, "--out", disk / "policy.onnx"]) == 2
    err = one_line(capsys)
    assert f"could not write {str(disk / 'policy.onnx')!r}: No space left on device (0 B free on its disk)" in err
    assert sorted(disk.iterdir()) == [filler]


def test_a_report_onto_a_full_disk_is_one_line_and_leaves_no_empty_directory(
    disk: Path, runs: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    filler = fill(disk)
    assert run_cli(["report", runs, *REPORT, "--out", disk / "reports" / "one"]) == 2
    err = one_line(capsys)
    assert "could not write" in err and "table.md" in err and "(0 B free on its disk)" in err, err
    assert sorted(disk.iterdir()) == [filler]


def test_an_atomic_write_that_fails_leaves_the_old_file_and_no_temporary_one(disk: Path) -> None:
    path = disk / "status.json"
    atomic_write_bytes(path, b'{"state": "running"}\n')
    fill(disk)
    with pytest.raises(WriteError, match=r"status\.json': No space left on device \(0 B free on its disk\)$"):
        atomic_write_bytes(path, b'{"state": "done"}\n')
    assert path.read_bytes() == b'{"state": "running"}\n' and leftovers(disk) == []
    # the last status on the way down goes over the old one's own block, padded to its length
    overwrite_in_place(path, b'{"state": "failed"}\n')
    assert json.loads(path.read_text()) == {"state": "failed"}


def test_a_csv_row_that_cannot_be_written_is_taken_back_and_a_resume_cuts_in_place(disk: Path) -> None:
    path = disk / "eval.csv"
    log = CSVLog(path, ["step", "note"])
    for step in (100, 200, 300):
        log.append({"step": step, "note": "x" * 1000})
    fill(disk)
    size = path.stat().st_size
    with pytest.raises(WriteError, match=r"eval\.csv': No space left on device"):
        log.append({"step": 400, "note": "x" * 4096})  # past the file's block: it needs one the disk has not
    log.close()
    assert path.stat().st_size == size and [r["step"] for r in read_rows(path)] == ["100", "200", "300"]
    CSVLog.truncate_after(path, 200)  # a resume from step 200, with no room for a second copy
    assert [r["step"] for r in read_rows(path)] == ["100", "200"]


def open_files() -> list[str]:
    paths = []
    for fd in os.listdir("/proc/self/fd"):
        with contextlib.suppress(OSError):  # the listing's own descriptor is gone by now
            paths.append(os.readlink(f"/proc/self/fd/{fd}"))
    return paths


def _records(path: Path) -> list[bytes]:
    """The records of a TFRecord file (length, its CRC, data, its CRC), the format TensorBoard reads."""
    data, records, at = path.read_bytes(), [], 0
    while at < len(data):
        (n,) = struct.unpack("Q", data[at : at + 8])
        records.append(data[at + 12 : at + 12 + n])
        at += 12 + n + 4
    return records


def test_tensorboard_events_are_written_in_the_callers_thread_and_a_full_disk_is_a_write_error(disk: Path) -> None:
    from tensorboardX.proto.event_pb2 import Event

    events = EventFile(disk, purge_step=100)
    events.add_scalar("eval/return_mean", 1.5, 200)
    events.close()
    parsed = [Event.FromString(r) for r in _records(events.path)]
    assert parsed[0].file_version == "brain.Event:2" and parsed[1].step == 100
    assert parsed[2].session_log.status == parsed[2].session_log.START and parsed[2].step == 100
    assert (parsed[3].step, parsed[3].summary.value[0].tag, parsed[3].summary.value[0].simple_value) == (
        200,
        "eval/return_mean",
        1.5,
    )
    events.path.unlink()
    events = EventFile(disk, purge_step=None)
    fill(disk)
    with pytest.raises(WriteError, match=r"events\.out\.tfevents\.\S+': No space left on device"):
        for step in range(200):  # more than its buffer holds, which goes to the disk on the way
            events.add_scalar("train/q", float(step), step)
        events.flush()
    with pytest.raises(WriteError):
        events.close()
    assert str(events.path) not in open_files()  # closed all the same: nothing is left to flush at exit


# --- a training run on a full disk: one line, status failed, exit status 1, and a resume that loses nothing


class FillingEnv(PointEnv):
    """The toy task, which fills ``disk`` at its first step once ``checkpoint`` (a run's first) is written."""

    disk: ClassVar[Path | None] = None  # None: fill nothing
    checkpoint: ClassVar[Path] = Path()  # the meta.json to wait for
    filled: ClassVar[Path | None] = None  # the file that filled the disk

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        cls = type(self)
        if cls.disk is not None and cls.checkpoint.exists():
            cls.filled, cls.disk = fill(cls.disk), None
        return super().step(action)


def _steps(path: Path) -> list[int]:
    return [int(r["step"]) for r in read_rows(path)]


def _resume_after_freeing(
    filler: Path, argv: Sequence[str | Path], run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    filler.unlink()
    assert run_cli([*argv, "--resume"]) == 0, capsys.readouterr().err
    assert _steps(run_dir / "eval.csv") == [100, 200, 300]  # not one lost or doubled
    assert _steps(run_dir / "progress.csv") == [50, 100, 150, 200, 250, 300]
    assert json.loads((run_dir / "status.json").read_text())["state"] == "done"
    assert leftovers(run_dir) == []


def test_a_run_started_with_8_kib_free_fails_in_one_line_and_resumes(
    disk: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv: list[str | Path] = ["train", "--env", "toy_envs:PointEnv", *TRAIN, "--out", disk / "runs"]
    filler = fill(disk, leave=8192)
    assert run_cli(argv) == 1
    err = one_line(capsys, logged=True)
    run_dir = disk / "runs" / "toy_envs_PointEnv" / "dpsac" / "seed_0"
    assert f"could not write '{run_dir}/" in err and "No space left on device (0 B free on its disk)" in err, err
    assert err.endswith("stopped at step 0, before its first checkpoint: free some space and continue it with --resume")
    status = json.loads((run_dir / "status.json").read_text())
    assert (status["state"], status["step"]) == ("failed", 0) and "No space left" in status["error"]
    assert leftovers(disk) == []
    _resume_after_freeing(filler, argv, run_dir, capsys)


def test_a_disk_that_fills_after_the_first_checkpoint_fails_in_one_line_and_resumes(
    disk: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv: list[str | Path] = ["train", "--env", "test_write_failures:FillingEnv", *TRAIN, "--out", disk / "runs"]
    run_dir = disk / "runs" / "test_write_failures_FillingEnv" / "dpsac" / "seed_0"
    FillingEnv.disk, FillingEnv.checkpoint = disk, run_dir / "checkpoint" / "meta.json"
    try:
        assert run_cli(argv) == 1
    finally:
        FillingEnv.disk = None
    err = one_line(capsys, logged=True)
    assert FillingEnv.filled is not None
    assert f"could not write '{run_dir}/" in err and "No space left on device (0 B free on its disk)" in err, err
    assert "its checkpoint at step 100 intact: free some space and continue it with --resume" in err, err
    status = json.loads((run_dir / "status.json").read_text())
    assert status["state"] == "failed" and status["step"] > 100 and "No space left" in status["error"]
    assert leftovers(disk) == []
    kept = read_rows(run_dir / "eval.csv")[:1]
    _resume_after_freeing(FillingEnv.filled, argv, run_dir, capsys)
    assert read_rows(run_dir / "eval.csv")[:1] == kept  # the rows up to the checkpoint are the ones written


def test_a_sweep_records_a_failure_it_cannot_write_without_a_second_error(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dpsac import runs
    from dpsac.runs.files import WriteError
    from dpsac.sweep import read_events
    from dpsac.sweep.unit import _record_failure

    def full(path: Path, data: bytes) -> None:
        raise WriteError(f"could not write {str(path)!r}: No space left on device (0 B free on its disk)")

    monkeypatch.setattr(runs, "atomic_write_bytes", full)
    run_dir = tmp_path / "Hopper-v5" / "sac" / "seed_0"
    _record_failure(run_dir, "WriteError: ...", tmp_path / "_sweep", sweep="s", run="Hopper-v5/sac/seed_0", error="x")
    assert not (run_dir / "error.txt").exists()
    assert [e["event"] for e in read_events(tmp_path)] == ["failed"]  # the event, an append, still went in
