"""dpsac reproduce: a run trained again from its config.json holds its record's rows, less the clocks (exit 0); a
row that parts is named with both values (exit 1); bad input is one line (exit 2)."""

from __future__ import annotations

import csv
import json
import shutil
import tempfile
from pathlib import Path

import pytest

from dpsac import Config, train
from dpsac.agents import resolve
from dpsac.cli import build_parser, config_from_args, main
from dpsac.config import ConfigError
from dpsac.report.load import NUMERIC_PACKAGES
from dpsac.reproduce import compare, read_record
from dpsac.runs.provenance import cpu_isa, lock, versions
from golden import COMMON, GOLDEN, RUNS, cpu_kind, reference_source
from golden import train as train_golden

# a real task, short: evaluations every 500 steps, progress rows every 250, updates from step 250
SETTINGS = dict(
    env="Pendulum-v1",
    total_steps=1_500,
    eval_every=500,
    eval_episodes=1,
    log_every=250,
    checkpoint_every=500,
    exploration_steps=250,
    hidden=(32, 32),
    batch_size=32,
    threads=1,
)


@pytest.fixture(scope="module")
def record(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return train(Config(algo="sac", out=str(tmp_path_factory.mktemp("record")), **SETTINGS), progress=False)  # type: ignore[arg-type]


def reproduce(capsys: pytest.CaptureFixture[str], *args: str | Path) -> tuple[int, list[str], list[str]]:
    """`dpsac reproduce ARGS`: its exit status, stdout's lines and stderr's lines but the training's log."""
    code = main(["reproduce", *map(str, args), "--no-progress", "-q"])
    out, err = capsys.readouterr()
    # a run in this process, where JAX is imported already, logs that its thread count is not JAX's
    return code, out.splitlines(), [line for line in err.splitlines() if not line.startswith("[dpsac]")]


def copy(record: Path, to: Path) -> Path:
    """A copy of the run in a runs tree of its own, <to>/<env>/<algo>/seed_<k>."""
    return Path(shutil.copytree(record, to / record.relative_to(record.parents[2])))


def edit(path: Path, step: int, column: str, value: str) -> str:
    """Sets ``column`` of ``path``'s row at ``step`` to ``value``; returns what it held."""
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    row, i = next(r for r in rows[1:] if r[0] == str(step)), rows[0].index(column)
    old, row[i] = row[i], value
    with open(path, "w", newline="") as f:
        csv.writer(f, lineterminator="\n").writerows(rows)
    return old


def test_a_run_trained_again_is_its_record_row_for_row(
    record: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(tempfile, "tempdir", str(tmp_path))  # where the reproduction's temporary directory goes
    code, out, err = reproduce(capsys, record)
    installed = lock()
    assert (code, err) == (0, [])
    assert out[:3] == [
        f"versions: the record's ({', '.join(f'{p} {versions()[p]}' for p in NUMERIC_PACKAGES)})",
        f"lock: the record's ({installed['sha256'][:12]})"
        if installed
        else "lock: none installed this environment or the run's",
        f"CPU: the record's instruction sets ({' '.join(cpu_isa()) or 'none of note'})",
    ]
    assert out[-1] == "identical in every row up to step 1500 (3 rows of eval.csv, 6 of progress.csv)"
    assert list(tmp_path.iterdir()) == []  # trained in a temporary directory, removed


def test_an_edited_cell_is_named_with_both_values(
    record: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    run = copy(record, tmp_path)
    was = edit(run / "eval.csv", 1000, "return_mean", "1160.25")
    code, out, err = reproduce(capsys, run, "--until", "1000")  # on the schedule: its evaluation at 1000 is compared
    assert (code, err) == (1, [])
    assert out[-1] == f"eval.csv, step 1000, column return_mean: recorded 1160.25, reproduced {was}"


def test_until_off_the_schedule_compares_the_rows_both_hold(
    record: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    code, out, err = reproduce(capsys, record, "--until", "1100", "--keep", tmp_path / "kept")
    assert (code, err) == (0, [])
    assert out[-2] == "identical in every row up to step 1100 (2 rows of eval.csv, 4 of progress.csv)"
    kept = tmp_path / "kept" / record.relative_to(record.parents[2])
    assert out[-1] == f"the reproduction is kept in {kept}"
    # its last evaluation, at 1100, is one the record's schedule has not: not compared
    assert [line.split(",")[0] for line in (kept / "eval.csv").read_text().splitlines()[1:]] == ["500", "1000", "1100"]


def test_a_difference_after_a_recorded_resume_names_it(record: Path, tmp_path: Path) -> None:
    run = copy(record, tmp_path)
    events = [
        {"time": "2026-01-01T00:00:00+0000", "event": "start", "run": "Pendulum-v1/sac/seed_0", "mode": "fresh"},
        {"time": "2026-01-01T00:01:00+0000", "event": "interrupted", "run": "Pendulum-v1/sac/seed_0", "step": 750},
        {
            "time": "2026-01-01T00:02:00+0000",
            "event": "start",
            "run": "Pendulum-v1/sac/seed_0",
            "mode": "resume",
            "reached": 750,
        },
    ]
    (tmp_path / "_sweep").mkdir()
    (tmp_path / "_sweep" / "events.jsonl").write_text("".join(json.dumps(e) + "\n" for e in events))
    was = edit(run / "progress.csv", 1000, "q", "7")
    verdict = compare(read_record(run), record, 1500)
    assert not verdict.identical
    assert verdict.lines[0] == f"progress.csv, step 1000, column q: recorded 7, reproduced {was}"
    assert verdict.lines[1].startswith("the run resumed at step 750, at or before this difference")
    edit(run / "progress.csv", 1000, "q", was)
    was = edit(run / "eval.csv", 500, "return_std", "1")  # before the resume: no resume explains it
    verdict = compare(read_record(run), record, 1500)
    assert verdict.lines == [f"eval.csv, step 500, column return_std: recorded 1, reproduced {was}"]


def test_a_row_that_one_side_lacks_is_a_difference(record: Path, tmp_path: Path) -> None:
    run = copy(record, tmp_path)
    lines = (run / "progress.csv").read_text().splitlines(keepends=True)
    (run / "progress.csv").write_text("".join(line for line in lines if not line.startswith("750,")))
    verdict = compare(read_record(run), record, 1500)
    assert verdict.lines == ["progress.csv, step 750: the reproduction has a row there, the record none"]
    verdict = compare(read_record(record), run, 1500)
    assert verdict.lines == ["progress.csv, step 750: the record has a row there, the reproduction none"]


def test_a_population_member_is_trained_with_its_population(record: Path, tmp_path: Path) -> None:
    run = copy(record, tmp_path)
    meta = json.loads((run / "config.json").read_text())
    for seeds, read in (([0, 1], (0, 1)), ([1, 2], None), ([0, 0], None), ("0 1", None)):
        (run / "config.json").write_text(json.dumps({**meta, "derived": {**meta["derived"], "population": seeds}}))
        if read is None:
            with pytest.raises(ConfigError, match="is not distinct seeds that hold its seed 0"):
                read_record(run)
        else:
            assert read_record(run).population == read


def test_a_task_the_file_names_by_its_module_is_the_users_to_give(record: Path, tmp_path: Path) -> None:
    run = copy(record, tmp_path)
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["env"] = "toy_envs:PointEnv"
    (run / "config.json").write_text(json.dumps(meta))
    assert read_record(run, env="toy_envs:PointEnv").cfg.env == "toy_envs:PointEnv"  # given: taken, not imported
    with pytest.raises(ConfigError, match="imports nothing that a file names"):
        read_record(run)


def _damaged_config(run: Path) -> None:
    (run / "config.json").write_text('{"config": {"seed": 0, "env"')


def _unknown_key(run: Path) -> None:
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["warp_speed"] = 9
    (run / "config.json").write_text(json.dumps(meta))


def _module_task(run: Path) -> None:
    meta = json.loads((run / "config.json").read_text())
    meta["config"]["env"] = "evilmod:Foo"
    (run / "config.json").write_text(json.dumps(meta))


def _no_config(run: Path) -> None:
    (run / "config.json").unlink()


def _torn_eval(run: Path) -> None:
    (run / "eval.csv").write_text("step,return_mean\n500,1.0,2.0\n1000,3.0\n")


@pytest.mark.parametrize(
    ("spoil", "args", "says"),
    [
        (None, ["--until", "0"], "until=0 is invalid: must be a positive integer"),
        (None, ["--until", "1600"], "until=1600 is invalid: the record in"),
        (_damaged_config, [], "config.json is damaged: not JSON"),
        (_unknown_key, [], "config.json is damaged: unknown configuration key(s) ['warp_speed']"),
        (_module_task, [], "names env='evilmod:Foo', a task made by importing the module 'evilmod'"),
        (_no_config, [], "it has no config.json"),
        (_torn_eval, [], "eval.csv is damaged: line 2 has 3 cells where its header has 2"),
    ],
)
def test_bad_input_is_one_line(
    record: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path, spoil: object, args: list[str], says: str
) -> None:
    run = copy(record, tmp_path)
    if callable(spoil):
        spoil(run)
    code, out, err = reproduce(capsys, run, *args)
    assert (code, out, len(err)) == (2, [], 1)
    assert err[0].startswith("dpsac: error: ") and says in err[0]


def test_bad_input_that_argparse_or_the_file_system_catches(
    record: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    with pytest.raises(SystemExit) as e:
        main(["reproduce", str(record), "--until", "1e3"])
    assert e.value.code == 2 and "invalid int value: '1e3'" in capsys.readouterr().err
    assert reproduce(capsys, tmp_path / "nothing")[0] == 2
    (tmp_path / "full" / "x").mkdir(parents=True)
    code, _, err = reproduce(capsys, record, "--keep", tmp_path / "full")
    assert (code, len(err)) == (2, 1) and "it exists and is not an empty directory" in err[0]


def test_a_record_whose_columns_are_not_the_reproductions_is_bad_input(
    record: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    run = copy(record, tmp_path)
    text = (run / "eval.csv").read_text()
    (run / "eval.csv").write_text(text.replace("return_std", "return_sd", 1))
    code, _, err = reproduce(capsys, run, "--until", "500")
    assert (code, len(err)) == (2, 1)
    assert "columns are not those its reproduction writes: return_sd in the record; return_std here alone" in err[0]


@pytest.mark.slow
def test_the_golden_records_as_this_cpu_kind_allows(capsys: pytest.CaptureFixture[str], tmp_path: Path) -> None:
    """The golden SAC run (tests/golden.py) reproduced from a config.json of its settings: identical on the CPU kind
    it was recorded on; on another, the CPU's note is said and the verdict is whatever the digits are."""
    kind = cpu_kind() if (GOLDEN / cpu_kind()).is_dir() else sorted(p.name for p in GOLDEN.iterdir())[0]
    cfg = resolve(config_from_args(build_parser().parse_args(["train", *COMMON, *RUNS["sac"]])))
    run = tmp_path / "runs" / cfg.env / "sac" / f"seed_{cfg.seed}"
    shutil.copytree(GOLDEN / kind / "sac" / f"seed_{cfg.seed}", run)
    meta = {"config": cfg.to_dict(), "versions": versions(cfg), "lock": lock()}  # kept with the lock's versions
    meta["hardware"] = {"cpu_isa": kind.split("-"), "jax_backend": "cpu"}
    (run / "config.json").write_text(json.dumps(meta))
    code, out, err = reproduce(capsys, run)
    assert err == []
    identical = "identical in every row up to step 2000 (2 rows of eval.csv, 8 of progress.csv)"
    if kind == cpu_kind():
        assert out[2] == f"CPU: the record's instruction sets ({' '.join(cpu_isa())})"
        assert (code, out[-1]) == (0, identical)
    else:
        assert out[2].startswith(f"CPU: differs: {' '.join(cpu_isa())} here, {kind.replace('-', ' ')} in the record")
        assert (code, out[-1]) == (0, identical) or (
            code == 1 and out[-1].split(",")[0] in ("eval.csv", "progress.csv")
        )


@pytest.mark.slow
def test_a_run_recorded_by_the_golden_reference_commit_is_reproduced_here(
    capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    """The golden SAC run trained here by tests/golden.py's reference source, with its own config.json: today's code
    trains it again to the digit on the same machine, whatever its CPU kind."""
    train_golden("sac", tmp_path / "runs", reference_source(tmp_path / "reference"))
    code, out, err = reproduce(capsys, tmp_path / "runs" / "Hopper-v5" / "sac" / "seed_3")
    assert err == []
    assert out[2] == f"CPU: the record's instruction sets ({' '.join(cpu_isa())})"
    assert (code, out[-1]) == (0, "identical in every row up to step 2000 (2 rows of eval.csv, 8 of progress.csv)")
