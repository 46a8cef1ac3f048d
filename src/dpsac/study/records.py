"""A study's records: what of each finished run is committed (a few kilobytes, never its checkpoint), the runs the
trainer stopped as diverged kept apart, and the records put back beside the runs on a new machine so that the
sweep skips what is done."""

from __future__ import annotations

from pathlib import Path

from dpsac.report.load import RECORD_FILES, load_runs
from dpsac.runs import atomic_write_bytes, reading
from dpsac.sweep import SWEEP_DIR
from dpsac.sweep.records import read_status

# the report reads RECORD_FILES; progress.csv (tens of kilobytes) keeps the temperature, losses and entropy
KEPT_FILES = (*RECORD_FILES, "progress.csv")
RUN_GLOB = "*/*/seed_*"


def _copy(run: Path, target: Path) -> None:
    target.mkdir(parents=True, exist_ok=True)
    for name in KEPT_FILES:
        if (run / name).is_file():
            atomic_write_bytes(target / name, (run / name).read_bytes())  # committed: never half a file


def keep_runs(src: Path, dest: Path) -> list[str]:
    """Copies the records of ``src``'s finished runs into ``dest`` (the sweep's events merged line by line, each
    line once); returns the names of the runs copied."""
    kept = []
    for run in load_runs(src) if any(src.glob(f"{RUN_GLOB}/eval.csv")) else []:  # none evaluated yet: none done
        if run.finished:
            _copy(run.path, dest / run.path.relative_to(src))
            kept.append(run.name)
    events = src / SWEEP_DIR / "events.jsonl"
    if events.exists():
        out = dest / SWEEP_DIR / "events.jsonl"
        out.parent.mkdir(parents=True, exist_ok=True)
        old = out.read_text().splitlines() if out.exists() else []
        seen = set(old)
        new = [line for line in events.read_text().splitlines() if line.strip() and line not in seen]
        atomic_write_bytes(out, "".join(f"{line}\n" for line in old + new).encode())
    return kept


def diverged_dir(records: Path) -> Path:
    """Where `dpsac study run` keeps the records of the runs the trainer stopped as diverged: beside ``records``."""
    return records.parent / "diverged"


def committed(records: Path, name: str) -> bool:
    """Whether run ``name`` has its finished records committed: done, or diverged (kept apart); ConfigError for a
    damaged status.json."""
    states = [
        (reading.read_status(d / name / "status.json") or {}).get("state") for d in (records, diverged_dir(records))
    ]
    return "done" in states or "diverged" in states


def state(run: Path) -> str | None:
    """The state a run's status.json says (None where it has none)."""
    return read_status(run).get("state")


def diverged_runs(runs: Path) -> list[str]:
    """The runs under ``runs`` that the trainer stopped as diverged: results, never trained again."""
    return sorted(p.relative_to(runs).as_posix() for p in runs.glob(RUN_GLOB) if state(p) == "diverged")


def keep_diverged(runs: Path, dest: Path) -> list[str]:
    """Copies the records of the diverged runs under ``runs`` into ``dest``; returns their names."""
    names = diverged_runs(runs)
    for name in names:
        _copy(runs / name, dest / name)
    return names


def put_back(kept: Path, runs: Path) -> list[str]:
    """Copies each committed run of ``kept`` that ``runs`` lacks back beside the runs (a new machine); returns
    their names."""
    back = []
    for record in sorted(kept.glob(RUN_GLOB)):
        name = record.relative_to(kept).as_posix()
        if (record / "status.json").is_file() and not (runs / name / "status.json").exists():
            _copy(record, runs / name)
            back.append(name)
    return back
