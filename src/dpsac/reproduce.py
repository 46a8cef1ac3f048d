"""`dpsac reproduce RUN_DIR`: train a recorded run again from its config.json, in a directory of its own, and
compare the eval.csv and progress.csv it writes with the record's, row by row, less the clocks.

The records are read as ``report/same.py`` reads them (each row by its step, the clock columns left out, cells
compared as the text they are), and config.json as the report reads it: untrusted input, of which nothing is
imported. The reproduction uses the run's own seed and settings; only what does not move a CPU's digits
(``threads``, ``device``) and what only logs elsewhere (W&B) may differ.
"""

from __future__ import annotations

import contextlib
import tempfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dpsac.agents import validate
from dpsac.config import Config, ConfigError, Device
from dpsac.envs import task_from_file
from dpsac.report.history import stops
from dpsac.report.load import NUMERIC_PACKAGES, read_config
from dpsac.report.same import CLOCKS, _rows
from dpsac.runs.provenance import cpu_isa, versions
from dpsac.runs.provenance import lock as installed_lock
from dpsac.runs.reading import damaged
from dpsac.runs.run_dir import run_dir_for

# the order the loop writes them at one step (it logs, then evaluates): the first difference in training order
FILES = ("progress.csv", "eval.csv")
Rows = dict[int, dict[str, str]]  # each row by its step, less the clocks


@dataclass(frozen=True)
class Record:
    """A recorded run as read for its reproduction: its configuration, provenance, rows and stops."""

    path: Path
    cfg: Config  # as recorded, but for the task where --env names it
    meta: dict[str, Any]  # config.json as read
    population: tuple[int, ...] | None  # the seeds it trained together with (its own among them)
    rows: dict[str, Rows]  # by file; a file the record lacks is not here (progress.csv of old records)
    stops: tuple[int, ...]  # the steps it stopped at and resumed from, as its sweep's events tell

    @property
    def reach(self) -> int:
        """The last step its records hold."""
        return max((step for rows in self.rows.values() for step in rows), default=0)


@dataclass(frozen=True)
class Verdict:
    identical: bool
    lines: list[str]  # the verdict line first, then what explains it


def read_record(run_dir: Path, env: str | None = None) -> Record:
    """The run recorded in ``run_dir``; ``env`` is the task where the user names it (a 'module:Name' task, which
    is never taken from the file). Any damage, or a task the file may not name, is a ConfigError."""
    if not run_dir.is_dir():
        raise ConfigError(f"run_dir={str(run_dir)!r} is invalid: not a directory")
    path = run_dir / "config.json"
    meta = read_config(path)
    if meta is None:
        raise ConfigError(f"run_dir={str(run_dir)!r} is invalid: it has no config.json, so no run to train again")
    try:
        cfg = Config.from_dict(meta["config"])
    except (ConfigError, TypeError) as e:
        raise damaged(path, str(e)) from None
    task = env or task_from_file(cfg.env, repr(str(path)))
    cfg = cfg.replace(env=task, wandb=False)  # a reproduction logs to no one's W&B project
    try:
        validate(cfg)
    except ConfigError as e:
        raise damaged(path, str(e)) from None
    rows = {name: _steps(run_dir / name) for name in FILES if (run_dir / name).exists()}
    if not rows.get("eval.csv"):
        raise ConfigError(f"{run_dir / 'eval.csv'} holds no evaluation: there is no record to compare with")
    return Record(run_dir, cfg, meta, _population(meta, cfg.seed, path), rows, _stops(run_dir, cfg))


def _steps(path: Path) -> Rows:
    rows = {}
    for text, row in _rows(path, CLOCKS[path.name]).items():
        if not (text.isascii() and text.isdigit()):
            raise damaged(path, f"its step {text!r} is not a step")
        rows[int(text)] = row
    return dict(sorted(rows.items()))


def _population(meta: dict[str, Any], seed: int, path: Path) -> tuple[int, ...] | None:
    seeds = meta.get("derived", {}).get("population") if isinstance(meta.get("derived"), dict) else None
    if seeds is None:
        return None
    ok = isinstance(seeds, list) and all(isinstance(s, int) and not isinstance(s, bool) and s >= 0 for s in seeds)
    if not ok or len(set(seeds)) != len(seeds) or seed not in seeds:
        raise damaged(path, f"its derived.population {seeds!r} is not distinct seeds that hold its seed {seed}")
    return tuple(seeds)


def _stops(run_dir: Path, cfg: Config) -> tuple[int, ...]:
    """Where the run resumed, from the sweep log of the runs tree <root>/<env>/<label>/seed_<k> it stands in."""
    parts = run_dir.resolve().parts
    if len(parts) < 4 or not parts[-1].startswith("seed_"):
        return ()
    return tuple(stops(run_dir.resolve().parents[2], "/".join(parts[-3:]), cfg.checkpoint_every))


def check_until(record: Record, until: int | None) -> int:
    """The step to train up to: ``until``, or the whole run (its total_steps, or as far as its records reach)."""
    if until is None:
        return min(record.cfg.total_steps, record.reach)
    if until <= 0:
        raise ConfigError(f"until={until} is invalid: must be a positive integer")
    if until > record.reach:
        raise ConfigError(f"until={until} is invalid: the record in {str(record.path)!r} reaches step {record.reach}")
    return until


def notes(record: Record) -> list[str]:
    """One line each: whether this machine's numeric package versions, lock and CPU are the record's."""
    need_not = "so the digits need not match"
    recorded, here = record.meta.get("versions", {}), versions()
    moved = [p for p in NUMERIC_PACKAGES if here.get(p) != recorded.get(p)]
    if moved:
        said = "; ".join(f"{p} {here.get(p)} here, {recorded.get(p) or 'not recorded'} in the record" for p in moved)
        lines = [f"versions: differ: {said}, {need_not}"]
    else:
        lines = [f"versions: the record's ({', '.join(f'{p} {here.get(p)}' for p in NUMERIC_PACKAGES)})"]
    lock, ours = (record.meta.get("lock") or {}).get("sha256"), (installed_lock() or {}).get("sha256")
    if lock == ours:
        lines.append(
            f"lock: the record's ({lock[:12]})" if lock else "lock: none installed this environment or the run's"
        )
    else:
        said = ", ".join(f"{(h or 'none')[:12]} {w}" for h, w in ((ours, "here"), (lock, "in the record")))
        same_numbers = "though the numeric packages are the record's" if not moved else need_not
        lines.append(f"lock: differs: {said}, {same_numbers}")
    isa, ours_isa = record.meta.get("hardware", {}).get("cpu_isa"), cpu_isa()
    if isa == ours_isa:
        lines.append(f"CPU: the record's instruction sets ({' '.join(isa) or 'none of note'})")
    else:
        theirs = " ".join(isa) if isa is not None else "not recorded"
        lines.append(
            f"CPU: differs: {' '.join(ours_isa) or 'none of note'} here, {theirs} in the record; XLA compiles for the "
            f"CPU it finds, {need_not}"
        )
    return lines


def default_device(record: Record) -> Device:
    """The record's device; a run that ran on the CPU is trained on the CPU, whatever ``auto`` would find here."""
    ran_on = record.meta.get("hardware", {}).get("jax_backend")
    return "cpu" if ran_on == "cpu" else record.cfg.device


@contextlib.contextmanager
def _scratch(keep: Path | None) -> Iterator[Path]:
    """Where the reproduction is trained: ``keep`` (new or empty, and kept), else a temporary directory."""
    if keep is None:
        with tempfile.TemporaryDirectory(prefix="dpsac-reproduce-") as tmp:
            yield Path(tmp)
        return
    if keep.exists() and (not keep.is_dir() or any(keep.iterdir())):
        raise ConfigError(f"keep={str(keep)!r} is invalid: it exists and is not an empty directory; name a new one")
    keep.mkdir(parents=True, exist_ok=True)
    yield keep


def reproduce(
    record: Record,
    until: int,
    *,
    threads: int = 1,
    device: Device | None = None,
    keep: Path | None = None,
    progress: bool = False,
) -> Verdict:
    """Train ``record``'s run again up to step ``until`` and compare its rows with the record's."""
    from dpsac.train import DivergenceError, train_population

    cfg = record.cfg.replace(total_steps=until, threads=threads, device=device or default_device(record))
    with _scratch(keep) as out:
        cfg = cfg.replace(out=str(out))
        lines = []
        try:
            train_population(cfg, record.population or [cfg.seed], progress=progress)
        except DivergenceError as e:
            lines.append(f"the reproduction diverged: {e}")
        verdict = compare(record, run_dir_for(out, cfg), until)
    kept = [f"the reproduction is kept in {run_dir_for(out, cfg)}"] if keep is not None else []
    return Verdict(verdict.identical, verdict.lines + lines + kept)


def compare(record: Record, reproduced: Path, until: int) -> Verdict:
    """Every row both runs should hold up to ``until``, the reproduction's against the record's: the steps of the
    record's schedule (every eval_every, every log_every, and its last step where the reproduction ends there)."""
    cfg, counts = record.cfg, {}
    every = {"eval.csv": cfg.eval_every, "progress.csv": cfg.log_every}
    first: tuple[int, int, str] | None = None  # (step, file's place, what differs) of the earliest difference
    for place, name in enumerate(FILES):
        if name not in record.rows:
            continue
        ours = _steps(reproduced / name) if (reproduced / name).exists() else {}
        _check_columns(record.path / name, record.rows[name], ours)
        # a run trained to a step off its schedule evaluates and logs there too: a row the record need not have
        due = {s for s in (*record.rows[name], *ours) if s <= until and s % every[name] == 0}
        steps = sorted(due | ({until} if until == cfg.total_steps else set()))
        counts[name] = len(steps)
        where = next(
            ((s, d) for s in steps if (d := _difference(record.rows[name].get(s), ours.get(s))) is not None), None
        )
        if where is not None and (first is None or (where[0], place) < first[:2]):
            first = (where[0], place, f"{name}, step {where[0]}{where[1]}")
    if first is None:
        progress = counts.get("progress.csv")
        said = "the record has no progress.csv" if progress is None else f"{progress} of progress.csv"
        rows = f"{counts['eval.csv']} row{'s' * (counts['eval.csv'] != 1)} of eval.csv, {said}"
        return Verdict(True, [f"identical in every row up to step {until} ({rows})"])
    lines = [first[2]]
    resumed = [s for s in record.stops if s <= first[0]]
    if resumed:
        lines.append(
            f"the run resumed at step {resumed[-1]}, at or before this difference (its sweep's events.jsonl): a run "
            "resumed before exact resume existed began a fresh episode there, which alone parts the digits after it"
        )
    return Verdict(False, lines)


def _difference(recorded: dict[str, str] | None, reproduced: dict[str, str] | None) -> str | None:
    """What part of a row differs, as ", column return_mean: recorded 1160.25, reproduced 1093.7"; None: alike."""
    if recorded is None:
        return ": the reproduction has a row there, the record none"
    if reproduced is None:
        return ": the record has a row there, the reproduction none"
    for column, value in recorded.items():
        if reproduced[column] != value:
            return f", column {column}: recorded {_cell(value)}, reproduced {_cell(reproduced[column])}"
    return None


def _cell(text: str) -> str:
    return text if text else "(empty)"


def _check_columns(path: Path, recorded: Rows, reproduced: Rows) -> None:
    """A record whose columns (less the clocks) are not those the reproduction writes cannot be compared."""
    theirs = set(next(iter(recorded.values()), {}))
    ours = set(next(iter(reproduced.values()), theirs))
    if theirs != ours:
        apart = ((theirs - ours, "in the record"), (ours - theirs, "here"))
        said = "; ".join(f"{', '.join(sorted(c))} {where}" for c, where in apart if c)
        raise ConfigError(f"{path}'s columns are not those its reproduction writes: {said} alone")
