"""The sweep's records beside its runs: names, the manifest, events, locks, logs, and each run's status."""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import time
from collections.abc import Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, get_args

from dpsac import runs
from dpsac.config import Config, ConfigError
from dpsac.runs import reading
from dpsac.sweep.grid import SWEEP_DIR

if TYPE_CHECKING:
    from dpsac.sweep.grid import Plan

ERROR_FILE = "error.txt"


def run_name(cfg: Config) -> str:
    """``<env>/<label>/seed_<k>``: the run directory relative to the sweep's out."""
    return runs.run_dir_for(cfg.out, cfg).relative_to(cfg.out).as_posix()


def run_log_path(records: Path, name: str) -> Path:
    return records / "logs" / f"{_record_name(name)}.log"


# --- the sweep's records


def now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _record_name(name: str) -> str:
    return name.replace("/", "__")


def log_event(records: Path, event: str, **fields: Any) -> None:
    """Append one JSON line; a single O_APPEND write, so lines from concurrent workers never interleave."""
    records.mkdir(parents=True, exist_ok=True)
    line = json.dumps({"time": now(), "event": event, **fields}) + "\n"
    fd = os.open(records / "events.jsonl", os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line.encode())
    finally:
        os.close(fd)


def read_events(out: str | os.PathLike[str]) -> list[dict[str, Any]]:
    """The sweep's events, in order; a last line without its newline (being written) is left out, and any other
    line that is not an event is one line naming the file (ConfigError), never a traceback."""
    path = Path(out) / SWEEP_DIR / "events.jsonl"
    if not path.exists():
        return []
    try:
        text = path.read_bytes().decode()
    except (OSError, UnicodeDecodeError) as e:
        raise ConfigError(f"{path} cannot be read as the sweep's events ({e})") from None
    lines = text.split("\n")
    events = []
    for n, line in enumerate(lines[:-1], 1):  # lines[-1]: "" after the last newline, or a line being written
        if not line.strip():
            continue
        try:
            event = json.loads(line)
        except ValueError:
            event = None
        if not (isinstance(event, dict) and isinstance(event.get("event"), str)):
            raise ConfigError(f"{path} is damaged: its line {n} is not a sweep event; move the file aside to go on")
        events.append(event)
    return events


def update_manifest(p: Plan) -> None:
    path = p.records / "manifest.json"
    manifest: dict[str, Any] = {"runs": {}}
    with contextlib.suppress(OSError, ValueError):
        read = runs.read_json(path)
        if isinstance(read, dict) and isinstance(read.get("runs"), dict):  # a damaged one is made again
            manifest = read
    for cfg in p.configs:
        manifest["runs"][run_name(cfg)] = {
            "env": cfg.env,
            "label": cfg.run_label,
            "algo": cfg.algo,
            "seed": cfg.seed,
            "total_steps": cfg.total_steps,
        }
    p.records.mkdir(parents=True, exist_ok=True)
    runs.atomic_write_json(path, manifest)


@contextlib.contextmanager
def run_lock(records: Path, name: str) -> Iterator[bool]:
    """Hold the run's lock while training it; yields False if another process holds it.

    flock, because the kernel releases it when its holder dies, even by SIGKILL: no stale lock to clean up.
    """
    path = records / "locks" / f"{_record_name(name)}.lock"
    path.parent.mkdir(parents=True, exist_ok=True)
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
    try:
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        yield True
    finally:
        os.close(fd)


def _lock_held(records: Path, name: str) -> bool:
    path = records / "locks" / f"{_record_name(name)}.lock"
    if not path.exists():
        return False
    fd = os.open(path, os.O_RDONLY)
    try:
        fcntl.flock(fd, fcntl.LOCK_SH | fcntl.LOCK_NB)
    except BlockingIOError:
        return True
    finally:
        os.close(fd)
    return False


# --- one run's state


RunState = Literal["done", "running", "interrupted", "failed", "pending"]


@dataclass(frozen=True)
class RunStatus:
    name: str
    state: RunState
    step: int
    total_steps: int | None
    last_eval: float | None
    error: str | None = None
    slurm: str | None = None  # the state of the run's last Slurm job, e.g. "RUNNING (job 1234_0)"


def read_status(run_dir: Path) -> dict[str, Any]:
    """A run's status.json; {} where it has none or a damaged one (``run_status`` names the damage): its training
    writes it anew."""
    return _status(run_dir)[0]


def _status(run_dir: Path) -> tuple[dict[str, Any], str | None]:
    try:
        return reading.read_status(run_dir / "status.json") or {}, None
    except ConfigError as e:
        return {}, str(e)


def first_line(text: str | None) -> str | None:
    return text.strip().splitlines()[0] if text and text.strip() else None


def run_status(out: Path, name: str, total_steps: int | None = None) -> RunStatus:
    """done / running / interrupted (stopped, resumable) / failed / pending, from the files alone.

    ``total_steps`` is what the sweep asks for; a run done at fewer steps is resumable, not done.
    """
    run_dir = out / name
    status, damage = _status(run_dir)
    state = status.get("state")
    step = int(status.get("step") or 0)
    total = total_steps if total_steps is not None else status.get("total_steps")
    error_path = run_dir / ERROR_FILE
    last_eval = status.get("last_eval")

    def make(s: RunState, error: str | None = None) -> RunStatus:
        return RunStatus(name, s, step, total, last_eval, error)

    if _lock_held(out / SWEEP_DIR, name):
        return make("running")
    if state == "done" and (total is None or step >= total):
        return make("done")
    if error_path.exists() or state in ("failed", "diverged"):
        text = error_path.read_text(errors="replace") if error_path.exists() else None  # only shown
        return make("failed", first_line(text) or status.get("error") or str(state))
    if status or runs.find_checkpoint(run_dir) is not None:
        return make("interrupted", damage)
    return make("pending", damage)


def run_statuses(out: str | os.PathLike[str]) -> list[RunStatus]:
    """Every run a sweep planned into ``out`` and every run directory found there, sorted by name."""
    root = Path(out)
    if not root.is_dir():
        raise ConfigError(f"status: {str(root)!r} is not a directory")
    planned: dict[str, int | None] = {}
    with contextlib.suppress(OSError, ValueError, AttributeError, KeyError, TypeError):
        # a damaged manifest lists no run not yet started: the runs on disk are still listed
        manifest = runs.read_json(root / SWEEP_DIR / "manifest.json")
        planned = {k: v.get("total_steps") for k, v in manifest["runs"].items()}
    for path in root.glob("*/*/seed_*"):
        if path.is_dir() and path.parent.parent.name != SWEEP_DIR:
            planned.setdefault(path.relative_to(root).as_posix(), None)
    return [run_status(root, name, total) for name, total in sorted(planned.items())]


def format_status(rows: Sequence[RunStatus]) -> str:
    if not rows:
        return "no runs"
    width = max(len(r.name) for r in rows)
    lines = [f"{'run':<{width}}  {'state':<11}  {'step':>17}  {'last eval':>10}"]
    for r in rows:
        total = "?" if r.total_steps is None else str(r.total_steps)
        ev = "-" if r.last_eval is None else f"{r.last_eval:.1f}"
        line = f"{r.name:<{width}}  {r.state:<11}  {f'{r.step}/{total}':>17}  {ev:>10}"
        lines.append(line + (f"  slurm: {r.slurm}" if r.slurm else "") + (f"  {r.error}" if r.error else ""))
    counts = {s: sum(r.state == s for r in rows) for s in get_args(RunState)}
    lines.append(f"{len(rows)} runs: " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    return "\n".join(lines)
