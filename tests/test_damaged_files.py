"""Files that are damaged on disk: each is one line naming it (exit 2), or, for a checkpoint that has one before
it, the documented fallback with one line naming what is wrong and the step the run resumes from."""

from __future__ import annotations

import json
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from dpsac import Config, ConfigError, train
from dpsac.cli import main
from dpsac.report.history import stops
from dpsac.report.load import read_events
from dpsac.report.same import first_difference

from helpers import TINY, read_rows

STUDY = Path(__file__).parents[1] / "docs" / "study" / "runs"
RUN = "Hopper-v5/sac/seed_0"  # the run each report case damages, among the four copied


def tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture
def runs(tmp_path: Path) -> Path:
    """Four of the study's committed runs and its sweep's events, as realistic records to damage."""
    root = tmp_path / "runs"
    for label in ("sac", "dpsac"):
        for seed in (0, 1):
            shutil.copytree(STUDY / "Hopper-v5" / label / f"seed_{seed}", root / "Hopper-v5" / label / f"seed_{seed}")
    shutil.copytree(STUDY / "_sweep", root / "_sweep")
    return root


def report(root: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    """``dpsac report`` on ``root`` (no figures, few resamples: the reading is what is tested); its exit status
    and stderr's lines."""
    capsys.readouterr()
    rc = main(["report", str(root), "--out", str(root.parent / "report"), "--no-figures", "--bootstrap-reps", "10"])
    return rc, capsys.readouterr().err.splitlines()


def assert_one_line_naming(lines: list[str], path: Path, *pieces: str) -> None:
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"dpsac: error: {path} is damaged: "), lines
    assert "Traceback" not in lines[0] and all(p in lines[0] for p in pieces), lines


# --- what is done to a file: each takes its bytes and gives the damaged ones


def insert(at: float, data: bytes) -> Callable[[bytes], bytes]:
    return lambda b: b[: int(len(b) * at)] + data + b[int(len(b) * at) :]


def truncate(b: bytes) -> bytes:
    return b[: len(b) // 2]


def edit_json(change: Callable[[Any], Any]) -> Callable[[bytes], bytes]:
    return lambda b: json.dumps(change(json.loads(b))).encode()


def without(*keys: str) -> Callable[[bytes], bytes]:
    """The JSON object with ``keys`` (dotted: "config.seed") deleted."""

    def change(d: Any) -> Any:
        for key in keys:
            *parents, last = key.split(".")
            inner = d
            for p in parents:
                inner = inner[p]
            del inner[last]
        return d

    return edit_json(change)


def setting(key: str, value: Any) -> Callable[[bytes], bytes]:
    """The JSON object with ``key`` (dotted) set to ``value``, a value of another kind than dpsac writes."""

    def change(d: Any) -> Any:
        *parents, last = key.split(".")
        inner = d
        for p in parents:
            inner = inner[p]
        inner[last] = value
        return d

    return edit_json(change)


def replace_line(n: int, text: str) -> Callable[[bytes], bytes]:
    """Line ``n`` (1-based) replaced by ``text``."""

    def change(b: bytes) -> bytes:
        lines = b.decode().split("\n")
        lines[n - 1] = text
        return "\n".join(lines).encode()

    return change


def cell(n: int, column: int, value: str) -> Callable[[bytes], bytes]:
    def change(b: bytes) -> bytes:
        lines = b.decode().split("\n")
        cells = lines[n - 1].split(",")
        cells[column] = value
        lines[n - 1] = ",".join(cells)
        return "\n".join(lines).encode()

    return change


def damage(path: Path, how: Callable[[bytes], bytes]) -> None:
    path.write_bytes(how(path.read_bytes()))


# (id, the file of RUN, what is done to it, a piece of the one line that must say so)
REPORT_CASES: list[tuple[str, str, Callable[[bytes], bytes], str]] = [
    ("eval-nul", "eval.csv", insert(0.5, b"\0"), "is NUL"),
    ("eval-0xff", "eval.csv", insert(0.5, b"\xff"), "(0xff) is not UTF-8 text"),
    ("eval-empty", "eval.csv", lambda b: b"", "it is empty"),
    ("eval-no-return-column", "eval.csv", lambda b: b.replace(b"return_mean", b"return_avg", 1), "no return_mean"),
    ("eval-text-in-a-number", "eval.csv", cell(3, 1, "lots"), "line 3: its return_mean 'lots' is not a number"),
    ("eval-step-infinite", "eval.csv", cell(4, 0, "inf"), "line 4: its step 'inf' is not a step"),
    ("eval-row-cut-short", "eval.csv", replace_line(5, "25000,1.0"), "line 5 has 2 cells where its header has"),
    ("config-truncated", "config.json", truncate, "not JSON"),
    ("config-0xff", "config.json", insert(0.3, b"\xff"), "is not UTF-8 text"),
    ("config-a-list", "config.json", lambda b: b"[1, 2]", "it is a list, not an object"),
    ("config-no-versions", "config.json", without("versions"), "it has no versions"),
    ("config-no-config", "config.json", without("config"), "it has no config.env"),
    ("config-no-seed", "config.json", without("config.seed"), "it has no config.seed"),
    ("config-seed-a-string", "config.json", setting("config.seed", "0"), "its config.seed is a string, not an integer"),
    (
        "config-version-a-number",
        "config.json",
        setting("versions.jax", 0.8),
        "its versions.jax is a number, not a string",
    ),
    ("config-hardware-a-list", "config.json", setting("hardware", ["cpu"]), "its hardware is a list, not an object"),
    ("config-lock-without-digest", "config.json", setting("lock", {"header": ""}), "it has no lock.sha256"),
    ("status-truncated", "status.json", truncate, "not JSON"),
    ("status-a-string", "status.json", lambda b: b'"done"', "it is a string, not an object"),
    ("status-no-state", "status.json", without("state"), "it has no state"),
    ("status-step-a-string", "status.json", setting("step", "100000"), "its step is a string, not an integer"),
]


@pytest.mark.parametrize(("name", "how", "piece"), [c[1:] for c in REPORT_CASES], ids=[c[0] for c in REPORT_CASES])
def test_a_damaged_record_stops_the_report_in_one_line_naming_it(
    runs: Path, name: str, how: Callable[[bytes], bytes], piece: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = runs / RUN / name
    damage(path, how)
    before = tree(runs)
    rc, lines = report(runs, capsys)
    assert rc == 2
    assert_one_line_naming(lines, path, piece)
    assert tree(runs) == before and not (runs.parent / "report").exists()


EVENT_CASES: list[tuple[str, Callable[[bytes], bytes], str]] = [
    ("0xff", insert(0.5, b"\xff"), "is not UTF-8 text"),
    ("a-line-not-json", replace_line(3, '{"time": "2026'), "line 3 is not JSON"),
    ("a-line-a-list", replace_line(3, "[]"), "line 3 is a list, not an object"),
    (
        "a-sweep-start-without-its-sweep",
        replace_line(1, '{"time": "t", "event": "sweep-start"}'),
        "line 1 has no sweep",
    ),
    (
        "a-resume-without-reached",
        replace_line(2, '{"time": "t", "event": "start", "run": "x", "mode": "resume"}'),
        "line 2 has no reached",
    ),
    (
        "a-step-a-string",
        replace_line(4, '{"time": "t", "event": "interrupted", "run": "x", "step": "7"}'),
        "line 4's step is a string",
    ),
]


@pytest.mark.parametrize(("how", "piece"), [c[1:] for c in EVENT_CASES], ids=[c[0] for c in EVENT_CASES])
def test_damaged_sweep_events_stop_the_report_and_the_history_in_one_line(
    runs: Path, how: Callable[[bytes], bytes], piece: str, capsys: pytest.CaptureFixture[str]
) -> None:
    path = runs / "_sweep" / "events.jsonl"
    damage(path, how)
    rc, lines = report(runs, capsys)
    assert rc == 2
    assert_one_line_naming(lines, path, piece)
    with pytest.raises(ConfigError) as e:
        stops(runs, RUN, 10_000)
    assert str(e.value).startswith(f"{path} is damaged: ") and piece in str(e.value)


def test_a_torn_last_row_or_event_is_a_note_not_an_error(runs: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """What a run or sweep being written leaves (a last line without its newline) is read up to it, as before."""
    events = runs / "_sweep" / "events.jsonl"
    whole = len(read_events(runs) or [])
    with events.open("a") as f:
        f.write('{"time": "2026-12-2')
    assert len(read_events(runs) or []) == whole
    with (runs / RUN / "eval.csv").open("a") as f:
        f.write("105000,7.")
    rc, lines = report(runs, capsys)
    assert rc == 0, lines
    assert any(f"{runs / RUN / 'eval.csv'} line 22 is incomplete or unreadable; skipped" in line for line in lines)


def write_csv(path: Path, text: str) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text)
    return path


@pytest.mark.parametrize(
    ("progress", "piece"),
    [
        (b"step,wall_time,sps,q\n1000,1.0,900,\xff\n", "is not UTF-8 text"),
        (b"wall_time,sps,q\n1.0,900,0.5\n", "its header has no step column"),
        (b"step,wall_time,sps,q\n1000,1.0,900,0.5,7\n2000,1,1,1\n", "line 2 has 5 cells where its header has 4"),
        (b"", "it is empty"),
    ],
    ids=["0xff", "no-step-column", "a-cell-too-many", "empty"],
)
def test_damaged_records_compared_for_the_same_digits_are_one_line(tmp_path: Path, progress: bytes, piece: str) -> None:
    record, other = tmp_path / "record", tmp_path / "other"
    for d in (record, other):
        write_csv(d / "eval.csv", "step,return_mean,wall_time\n5000,12.5,60.1\n")
        write_csv(d / "progress.csv", "step,wall_time,sps,q\n1000,1.0,900,0.5\n")
    assert first_difference(record, other) is None
    (other / "progress.csv").write_bytes(progress)
    with pytest.raises(ConfigError) as e:
        first_difference(record, other)
    assert str(e.value).startswith(f"{other / 'progress.csv'} is damaged: ") and piece in str(e.value)


# --- checkpoints: a tiny real run with two of them (steps 200 and 300), damaged, then resumed

# test_reliability.py's toy task at the shared tiny settings, so that the suite compiles its programs once for both
TOY: dict[str, Any] = dict(algo="dpsac", env="toy_envs:PointEnv", **TINY)


def flags(settings: dict[str, Any]) -> list[str]:
    """The command line of ``settings``, as ``dpsac train`` takes it."""
    out: list[str] = []
    for k, v in settings.items():
        out += [f"--{k.replace('_', '-')}", *map(str, v if isinstance(v, tuple) else (v,))]
    return out


@pytest.fixture(scope="module")
def trained(tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("trained")
    return train(Config(out=str(out), total_steps=300, **TOY), progress=False)


@pytest.fixture
def run_dir(trained: Path, tmp_path: Path) -> Path:
    """A copy of the trained run, to damage: checkpoint/ at step 300, checkpoint.prev/ at step 200."""
    d = tmp_path / "out" / trained.relative_to(trained.parents[2])
    shutil.copytree(trained, d)
    return d


def resume(run_dir: Path, capsys: pytest.CaptureFixture[str]) -> tuple[int, list[str]]:
    """``dpsac train ... --resume`` on to step 400, warnings alone; its exit status and stderr's lines."""
    capsys.readouterr()
    out = str(run_dir.parents[2])
    rc = main(["train", *flags(TOY), "--total-steps", "400", "--out", out, "--resume", "--no-progress", "-q"])
    # the toy task's own line (its state cannot be saved, so a resume starts a fresh episode) is not the damage's
    return rc, [ln for ln in capsys.readouterr().err.splitlines() if "in a fresh episode:" not in ln]


def assert_resumed_from_200(run_dir: Path) -> None:
    assert [int(r["step"]) for r in read_rows(run_dir / "eval.csv")] == [100, 200, 300, 400]
    assert json.loads((run_dir / "status.json").read_text())["state"] == "done"


@pytest.mark.parametrize(
    ("how", "piece"),
    [
        (truncate, "is damaged: not JSON (Expecting"),
        (insert(0.5, b"\0\xff"), "is damaged: not JSON ("),
        (without("meta"), "is not a dpsac checkpoint's metadata"),
        (setting("meta.step", 250), "does not match its checksum"),
    ],
    ids=["truncated", "nul-and-0xff", "without-its-metadata", "another-step"],
)
def test_a_damaged_newest_meta_json_names_itself_and_the_step_resumed_from(
    run_dir: Path, how: Callable[[bytes], bytes], piece: str, capsys: pytest.CaptureFixture[str]
) -> None:
    meta = run_dir / "checkpoint" / "meta.json"
    damage(meta, how)
    rc, lines = resume(run_dir, capsys)
    assert rc == 0, lines
    assert len(lines) == 1, lines
    assert lines[0].startswith(f"[dpsac] {meta} {piece}"), lines
    assert lines[0].endswith("; resuming from checkpoint.prev at step 200 instead"), lines
    assert_resumed_from_200(run_dir)


def test_a_deleted_newest_checkpoint_is_said_with_the_step_resumed_from(
    run_dir: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    shutil.rmtree(run_dir / "checkpoint")
    rc, lines = resume(run_dir, capsys)
    assert rc == 0, lines
    assert lines == [
        f"[dpsac] {run_dir / 'checkpoint'}, the run's newest checkpoint, is missing (its status.json had reached "
        "step 300); resuming from checkpoint.prev at step 200 instead"
    ]
    assert_resumed_from_200(run_dir)


def lone_damaged(run_dir: Path) -> None:
    shutil.rmtree(run_dir / "checkpoint.prev")
    damage(run_dir / "checkpoint" / "meta.json", truncate)


def both_damaged(run_dir: Path) -> None:
    damage(run_dir / "checkpoint" / "meta.json", truncate)
    damage(run_dir / "checkpoint.prev" / "state.safetensors", insert(0.5, b"\xff"))


def eval_damaged(run_dir: Path) -> None:
    damage(run_dir / "eval.csv", insert(0.5, b"\xff"))


@pytest.mark.parametrize(
    ("how", "pieces"),
    [
        (lone_damaged, ["no valid checkpoint in", "(checkpoint: meta.json is damaged: not JSON", "--overwrite"]),
        (
            both_damaged,
            [
                "(checkpoint: meta.json is damaged: not JSON",
                "checkpoint.prev: state.safetensors does not match its checksum)",
            ],
        ),
        (eval_damaged, ["cannot resume", "its eval.csv is damaged", "0xff"]),
    ],
    ids=["its-only-checkpoint", "both-checkpoints", "its-eval-csv"],
)
def test_a_run_that_cannot_resume_says_why_in_one_line_and_is_left_as_it_was(
    run_dir: Path, how: Callable[[Path], None], pieces: list[str], capsys: pytest.CaptureFixture[str]
) -> None:
    """Without an intact checkpoint a resume stops (it used to start a lone damaged one again from step 0,
    dropping its rows); the run directory is untouched, for the user to mend or --overwrite."""
    how(run_dir)
    before = tree(run_dir)
    rc, lines = resume(run_dir, capsys)
    assert rc == 2
    assert len(lines) == 1 and lines[0].startswith("dpsac: error: "), lines
    assert all(p in lines[0] for p in pieces), lines
    assert tree(run_dir) == before


def test_a_sweeps_damaged_events_are_one_line_and_a_line_being_written_is_left_out(tmp_path: Path) -> None:
    from dpsac.config import ConfigError
    from dpsac.sweep import read_events

    records = tmp_path / "_sweep"
    records.mkdir()
    events = records / "events.jsonl"
    events.write_text('{"event": "start", "run": "a"}\n{"event": "done", "ru')  # the last one being written
    assert [e["event"] for e in read_events(tmp_path)] == ["start"]
    events.write_text('{"event": "start", "run": "a"}\n\x00\x00\x00\n{"event": "done", "run": "a"}\n')
    with pytest.raises(ConfigError, match=r"events.jsonl is damaged: its line 2 is not a sweep event"):
        read_events(tmp_path)
    events.write_bytes(b'{"event": "start"}\n\xff\n')
    with pytest.raises(ConfigError, match=r"cannot be read as the sweep's events"):
        read_events(tmp_path)


def test_a_sweep_status_with_a_damaged_manifest_lists_the_runs_on_disk(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    (tmp_path / "_sweep").mkdir()
    (tmp_path / "_sweep" / "manifest.json").write_text('["not", "a", "manifest"]')
    run = tmp_path / "Hopper-v5" / "sac" / "seed_0"
    run.mkdir(parents=True)
    (run / "status.json").write_text(json.dumps({"state": "done", "step": 300, "total_steps": 300}))
    assert main(["sweep", "--status", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    assert "Hopper-v5/sac/seed_0" in out and "1 runs: 1 done" in out, out


@pytest.mark.parametrize(
    ("status", "piece"),
    [
        ('{"state": "running", "step": "abc"}', "its step is a string, not an integer"),
        ('{"state": "done", "step": 5, "total_steps": "x"}', "its total_steps is a string, not an integer"),
        ('{"state": "done", "step": 5, "last_eval": "x"}', "its last_eval is a string, not a number"),
        ('{"state": "done", "st', "not JSON"),
        ("[1, 2]", "it is a list, not an object"),
    ],
)
def test_a_sweep_status_with_a_damaged_status_json_names_it_on_the_runs_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], status: str, piece: str
) -> None:
    """A damaged status.json is no run's state: the run is listed as not done, with one line naming the damage,
    and a rerun of the sweep trains it (its training writes status.json anew)."""
    run = tmp_path / "Hopper-v5" / "sac" / "seed_0"
    run.mkdir(parents=True)
    (run / "status.json").write_text(status)
    assert main(["sweep", "--status", str(tmp_path)]) == 0
    out = capsys.readouterr().out
    line = next(ln for ln in out.splitlines() if ln.startswith("Hopper-v5/sac/seed_0"))
    assert " pending " in line and f"{run / 'status.json'} is damaged: {piece}" in line, out
    assert "Traceback" not in out
