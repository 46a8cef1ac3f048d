"""What a run's records say beyond its scores: its stops and fresh starts (the sweep's events), and whether
another run's records hold the same digits."""

from __future__ import annotations

import json
from pathlib import Path

from dpsac.report.history import fresh_starts, stops
from dpsac.report.same import first_difference

RUN = "Hopper-v5/sac/seed_0"


def write_events(root: Path, lines: list[tuple[str, str, dict[str, object]]]) -> Path:
    events = root / "_sweep" / "events.jsonl"
    events.parent.mkdir(exist_ok=True)
    rows = [{"time": f"2026-12-21T10:{t}:00+0000", "event": e, "run": RUN, **x} for t, e, x in lines]
    events.write_text("".join(json.dumps(r) + "\n" for r in sorted(rows, key=lambda r: str(r["event"]))))  # any order
    return events


def test_the_stops_of_a_run_come_from_the_sweeps_events(tmp_path: Path) -> None:
    events = write_events(
        tmp_path,
        [
            ("00", "start", {"mode": "fresh"}),
            ("01", "interrupted", {"step": 25757, "signal": "SIGTERM"}),  # checkpointed where it stood
            ("02", "start", {"mode": "resume", "reached": 25757}),
            ("04", "start", {"mode": "resume", "reached": 35000}),  # killed outright: its checkpoint was at 30,000
            ("03", "start", {"mode": "fresh", "run": "Hopper-v5/dpsac/seed_0"}),  # another run's
            ("05", "interrupted", {"step": 40000, "signal": "SIGTERM"}),
            ("06", "start", {"mode": "resume", "reached": 40000}),  # on a checkpoint's step: either way the same
        ],
    )
    assert stops(tmp_path, RUN, 10_000) == [25757, 30000, 40000]
    assert fresh_starts(tmp_path, RUN) == 1 and fresh_starts(tmp_path, "Hopper-v5/dpsac/seed_0") == 1
    # a restart without a checkpoint begins the run's history again
    later = {"time": "2026-12-21T10:07:00+0000", "event": "start", "run": RUN, "mode": "restart"}
    with events.open("a") as f:
        f.write(json.dumps(later) + "\n")
    assert stops(tmp_path, RUN, 10_000) == [] and fresh_starts(tmp_path, RUN) == 2
    events.unlink()  # a run trained without a sweep: no stops known
    assert stops(tmp_path, RUN, 10_000) == [] and fresh_starts(tmp_path, RUN) == 0


def write_csvs(d: Path, evals: list[str], progress: list[str]) -> Path:
    d.mkdir(parents=True)
    (d / "eval.csv").write_text("\n".join(evals) + "\n")
    (d / "progress.csv").write_text("\n".join(progress) + "\n")
    return d


def test_two_runs_are_the_same_but_for_the_clocks_and_the_columns_and_rows_only_one_has(tmp_path: Path) -> None:
    record = write_csvs(
        tmp_path / "a",
        ["step,return_mean,wall_time", "5000,12.5,60.1", "10000,20.25,120.0"],
        ["step,wall_time,sps,q", "1000,1.0,900,0.5"],
    )
    other = write_csvs(  # other clocks, a bias column more, a resume's row more
        tmp_path / "b",
        ["step,return_mean,wall_time,bias", "5000,12.5,99.0,3", "7777,1.0,1.0,1", "10000,20.25,300.5,4"],
        ["step,wall_time,sps,q", "1000,2.5,400,0.5"],
    )
    assert first_difference(record, other) is None
    assert first_difference(other, record) == "its eval.csv differs at step 5000 (bias)"
    (other / "eval.csv").write_text("step,return_mean,wall_time\n5000,12.5,1\n10000,20.250001,1\n")
    assert first_difference(record, other) == "its eval.csv differs at step 10000 (return_mean)"
    (other / "eval.csv").write_text("step,return_mean,wall_time\n5000,12.5,1\n")
    assert first_difference(record, other) == "its eval.csv differs at step 10000 (no such row)"
    (other / "eval.csv").write_text("step,return_mean,wall_time\n5000,12.5,1\n10000,20.25,1\n")
    (other / "progress.csv").write_text("step,wall_time,sps,q\n1000,1.0,900,0.6\n")
    assert first_difference(record, other) == "its progress.csv differs at step 1000 (q)"
    (other / "progress.csv").unlink()
    assert first_difference(record, other) == "it has no progress.csv"
    (record / "progress.csv").unlink()  # records kept before progress.csv was: eval.csv alone is compared
    assert first_difference(record, other) is None
