"""Reading run directories, the report's only input: config.json, status.json, eval.csv, error.txt, and the
sweep's events.jsonl.

Nothing here imports the agents or JAX: a report can be made on any machine that has the files. Each file is
untrusted input, read as UTF-8 JSON or CSV and never evaluated, and checked for the shape the report reads: a
damaged or foreign one is one line naming it (ConfigError), never a traceback or a silent guess.
"""

from __future__ import annotations

import csv
import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from dpsac.config import ConfigError
from dpsac.runs.reading import (
    damaged,
    json_field,
    json_strings,
    json_value,
    kind_of,
    read_json_object,
    read_status,
    read_text,
)
from dpsac.sweep.grid import SWEEP_DIR


@dataclass(frozen=True)
class Table:
    """A CSV record as read: its header and its rows, each with its line number."""

    header: list[str]
    rows: list[tuple[int, list[str]]]  # (line number, cells) of each non-blank line after the header
    open_line: int | None  # the last line's number where no newline ends it: a row being written, maybe torn


def read_table(path: Path, columns: Sequence[str]) -> Table:
    """``path`` as dpsac's CSV logs write it, whose header holds ``columns``; a row of another length than the
    header's is damage, but for an open last line (``Table.open_line``), which its reader judges."""
    text = read_text(path)
    if not text:
        raise damaged(path, "it is empty, without even its header")
    lines = text.split("\n")
    if lines[-1] == "":
        lines.pop()  # the newline that ends the last row
        open_line = None
    else:
        open_line = len(lines)
    try:
        parsed = list(csv.reader(lines))
    except csv.Error as e:
        raise damaged(path, f"not CSV ({e})") from None
    header = parsed[0]
    missing = [c for c in columns if c not in header]
    if missing:
        raise damaged(path, f"its header has no {', '.join(missing)} column{'s' * (len(missing) > 1)}")
    rows = []
    for n, cells in enumerate(parsed[1:], start=2):
        if not cells:
            continue  # a blank line holds no row
        if len(cells) != len(header) and n != open_line:
            raise damaged(path, f"line {n} has {len(cells)} cells where its header has {len(header)}")
        rows.append((n, cells))
    return Table(header, rows, open_line)


# --- a run's files


@dataclass(frozen=True)
class RunData:
    """One run directory as read: its identity, how far it got, and its evaluation curve."""

    env: str
    label: str  # the directory's algo part: the algo, or a sweep variant's label
    algo: str
    seed: int
    path: Path
    state: str  # status.json's state (done, running, interrupted, failed, diverged), or failed/unknown
    step: int  # environment steps reached
    total_steps: int | None
    steps: np.ndarray  # [evaluations] int64, increasing
    returns: np.ndarray  # [evaluations] float64: each evaluation's mean episode return
    problems: tuple[str, ...] = ()  # what could not be read as expected, said in the report
    # eval.csv's estimation-bias columns (bias_*, with --bias-episodes), each [evaluations] float64, NaN where empty
    bias: Mapping[str, np.ndarray] = field(default_factory=dict)

    @property
    def name(self) -> str:
        return f"{self.env} / {self.label} / seed {self.seed}"

    @property
    def finished(self) -> bool:
        return self.state == "done" and (self.total_steps is None or self.step >= self.total_steps)


def read_config(path: Path) -> dict[str, Any] | None:
    """A run's config.json, None where it has none; one without the configuration and versions the report reads
    (or with a value of another kind) is damaged, so that no run is judged without its provenance."""
    if not path.exists():
        return None
    d = read_json_object(path)
    for key, kind in (("config.env", str), ("config.algo", str), ("config.seed", int), ("config.total_steps", int)):
        json_field(d, key, kind, path, required=True)
    for pkg in json_field(d, "versions", dict, path, required=True):
        json_field(d, f"versions.{pkg}", str, path)  # null: not installed
    json_field(d, "git_commit", str, path)
    for key, kind in (("cpu", str), ("cpu_count", int), ("jax_backend", str)):
        json_field(d, f"hardware.{key}", kind, path)
    json_strings(d, "hardware.cpu_isa", path)
    json_strings(d, "hardware.accelerators", path)
    json_field(d, "lock.sha256", str, path, required=d.get("lock") is not None)  # null: no lock installed it
    return d


@dataclass(frozen=True)
class EvalCurve:
    """eval.csv as read: the steps, each evaluation's mean return, the bias diagnostic's columns, what went wrong."""

    steps: np.ndarray  # [evaluations] int64, increasing
    returns: np.ndarray  # [evaluations] float64
    bias: dict[str, np.ndarray]  # bias_* column -> [evaluations] float64 (NaN where the cell is empty)
    problems: list[str]


def _number(column: str, text: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise ValueError(f"its {column} {text!r} is not a number") from None


def _step(text: str) -> int:
    value = _number("step", text)
    if not value.is_integer() or not 0 <= value <= 2**53:  # NaN and infinities are not integers either
        raise ValueError(f"its step {text!r} is not a step")
    return int(value)


def read_eval_csv(path: Path) -> EvalCurve:
    """A torn last row (a run being written) is skipped and said; a step that appears twice keeps its last row
    and is said too; any other row that is not numbers where numbers go is damage (ConfigError)."""
    problems: list[str] = []
    if not path.exists():
        return EvalCurve(np.zeros(0, np.int64), np.zeros(0), {}, problems)
    table = read_table(path, ("step", "return_mean"))
    i_step, i_ret = table.header.index("step"), table.header.index("return_mean")
    bias_cols = {name: i for i, name in enumerate(table.header) if name.startswith("bias")}
    by_step: dict[int, tuple[float, dict[str, float]]] = {}
    repeated: list[int] = []
    for n, row in table.rows:
        try:
            if len(row) != len(table.header):
                raise ValueError(f"has {len(row)} cells where its header has {len(table.header)}")
            step, ret = _step(row[i_step]), _number("return_mean", row[i_ret])
            extra = {name: _number(name, row[i]) if row[i] != "" else math.nan for name, i in bias_cols.items()}
        except ValueError as e:
            if n != table.open_line:
                raise damaged(path, f"line {n}: {e}") from None
            problems.append(f"{path} line {n} is incomplete or unreadable; skipped")
            continue
        if step in by_step:
            repeated.append(step)
        by_step[step] = (ret, extra)
    if repeated:
        problems.append(f"{path} repeats step(s) {sorted(set(repeated))}; the last row of each is used")
    steps = np.array(sorted(by_step), dtype=np.int64)
    returns = np.array([by_step[int(s)][0] for s in steps], dtype=np.float64)
    bias = {name: np.array([by_step[int(s)][1][name] for s in steps], np.float64) for name in bias_cols}
    return EvalCurve(steps, returns, bias, problems)


def read_run(path: Path, root: Path) -> RunData:
    cfg = (read_config(path / "config.json") or {}).get("config", {})
    status = read_status(path / "status.json") or {}
    rel = path.relative_to(root).parts  # (<env>, <label>, seed_<k>)
    label = rel[1]
    seed_text = rel[2].removeprefix("seed_")
    seed = int(cfg.get("seed", seed_text if seed_text.isdigit() else -1))
    state = str(status.get("state") or ("failed" if (path / "error.txt").exists() else "unknown"))
    if (path / "error.txt").exists() and state != "done":
        state = "failed"
    curve = read_eval_csv(path / "eval.csv")
    steps = curve.steps
    total = status.get("total_steps") or cfg.get("total_steps")
    return RunData(
        env=str(cfg.get("env", rel[0])),
        label=label,
        algo=str(cfg.get("algo", label)),
        seed=seed,
        path=path,
        state=state,
        step=int(status.get("step") or (int(steps[-1]) if len(steps) else 0)),
        total_steps=int(total) if total is not None else None,
        steps=steps,
        returns=curve.returns,
        problems=tuple(curve.problems),
        bias=curve.bias,
    )


# a run's files that the report reads: all a run leaves behind once it is done, its checkpoint aside
RECORD_FILES = ("eval.csv", "status.json", "config.json", "error.txt")


def find_run_dirs(root: Path) -> Iterable[Path]:
    """``<root>/<env>/<label>/seed_<k>/`` directories holding any of a run's files."""
    for path in sorted(root.glob("*/*/seed_*")):
        if path.is_dir() and path.parts[-3] != SWEEP_DIR and any((path / f).exists() for f in RECORD_FILES):
            yield path


def load_runs(root: str | Path) -> list[RunData]:
    root = Path(root)
    if not root.is_dir():
        raise ConfigError(f"runs={str(root)!r} is invalid: not a directory")
    found = [read_run(p, root) for p in find_run_dirs(root)]
    if not found:
        raise ConfigError(
            f"runs={str(root)!r} is invalid: it holds no run directories (<runs>/<env>/<algo>/seed_<k>/eval.csv)"
        )
    return found


# the fields of the sweep's events that their readers use, by event: (key, kind, required)
EVENT_FIELDS: dict[str, tuple[tuple[str, type, bool], ...]] = {
    "sweep-start": (("sweep", str, True),),
    "sweep-end": (("sweep", str, True),),
    "start": (("run", str, True), ("mode", str, False), ("reached", int, False)),
    "interrupted": (("run", str, True), ("step", int, False)),
}


def read_events(root: Path) -> list[dict[str, Any]] | None:
    """The sweep's events.jsonl under the runs tree ``root``, in its order; None where there is none.

    An open last line (no newline: a sweep writing it) that is not JSON is left out; any other line that is not
    an event, with the fields its readers use of their kinds, is damage.
    """
    path = root / SWEEP_DIR / "events.jsonl"
    if not path.exists():
        return None
    text = read_text(path)
    lines = text.split("\n")
    events = []
    for n, line in enumerate(lines, start=1):
        if not line.strip():
            continue
        try:
            e = json_value(line)
        except ValueError as err:
            if n == len(lines):  # the last line, with no newline after it: torn as it was written
                continue
            raise damaged(path, f"line {n} is {err}") from None
        where = f"line {n}"
        if not isinstance(e, dict):
            raise damaged(path, f"{where} is {kind_of(e)}, not an object")
        kind = json_field(e, "event", str, path, required=True, where=where)
        json_field(e, "time", str, path, required=True, where=where)
        json_field(e, "run", str, path, where=where)
        for key, of, required in EVENT_FIELDS.get(kind, ()):
            json_field(e, key, of, path, required=required, where=where)
        if kind == "start" and e.get("mode") == "resume":
            json_field(e, "reached", int, path, required=True, where=where)
        if kind == "sweep-start":
            json_strings(e, "argv", path, where=where)
        events.append(e)
    return events


def _counted(n: Counter[str]) -> str:
    return ", ".join(f"{k} ({v} run{'s' * (v != 1)})" for k, v in sorted(n.items()))


def _parse_time(text: Any) -> datetime | None:
    try:
        return datetime.strptime(str(text), "%Y-%m-%dT%H:%M:%S%z")
    except ValueError:
        return None


# the packages whose versions can move a run's numbers: runs compared under different ones are flagged
NUMERIC_PACKAGES = ("jax", "jaxlib", "mujoco", "gymnasium", "numpy", "optax")


def read_provenance(root: str | Path, found: Sequence[RunData]) -> dict[str, Any]:
    """What made these runs, from their config.json and the sweep's events: commits, versions, hardware,
    the sweep commands with their wall time, the runs' training time, and warnings where the runs were made
    under different package versions, locks or kinds of CPU."""
    commits, versions, machines = set(), set(), set()
    packages: dict[str, Counter[str]] = {pkg: Counter() for pkg in NUMERIC_PACKAGES}
    cpus: Counter[str] = Counter()
    locks: Counter[str] = Counter()
    train_s = 0.0
    for r in found:
        d = read_config(r.path / "config.json") or {}
        if d.get("git_commit"):
            commits.add(str(d["git_commit"]))
        if d.get("versions", {}).get("dpsac"):
            versions.add(str(d["versions"]["dpsac"]))
        for pkg in NUMERIC_PACKAGES:
            packages[pkg][str(d.get("versions", {}).get(pkg) or "not recorded")] += 1
        hw = d.get("hardware", {})
        if hw:
            machines.add(f"{hw.get('cpu')}, {hw.get('cpu_count')} cores, {hw.get('jax_backend')}")
            isa = " ".join(hw["cpu_isa"]) if "cpu_isa" in hw else "instruction sets not recorded"
            accelerators = ", ".join(hw.get("accelerators") or [])
            cpus[f"{hw.get('cpu')} ({isa})" + (f" with {accelerators}" if accelerators else "")] += 1
        lock = d.get("lock")
        locks[str(lock["sha256"])[:12] if lock else "no lock"] += 1
        train_s += float((read_status(r.path / "status.json") or {}).get("train_time_s") or 0.0)
    warnings = [
        f"the runs were made under different {pkg} versions: {_counted(n)}" for pkg, n in packages.items() if len(n) > 1
    ]
    if len(locks) > 1:
        warnings.append(f"the runs were installed from different locks: {_counted(locks)}")
    if len(cpus) > 1:
        warnings.append(
            f"the runs ran on different CPUs: {_counted(cpus)}; the same seed gives the same run only with the same "
            "versions on the same kind of CPU"
        )
    sweeps: dict[str, dict[str, Any]] = {}
    for e in read_events(Path(root)) or []:
        if e["event"] == "sweep-start":
            sweeps[e["sweep"]] = {"id": e["sweep"], "argv": e.get("argv"), "start": e["time"], "end": None}
        elif e["event"] == "sweep-end" and e["sweep"] in sweeps:
            sweeps[e["sweep"]]["end"] = e["time"]
    for s in sweeps.values():
        start, end = _parse_time(s["start"]), _parse_time(s["end"])
        s["wall_s"] = (end - start).total_seconds() if start and end else None  # None: running, or killed
    return {
        "git_commits": sorted(commits),
        "dpsac_versions": sorted(versions),
        "machines": sorted(machines),
        "warnings": warnings,
        "sweeps": list(sweeps.values()),
        "sweeps_wall_s": sum(s["wall_s"] or 0.0 for s in sweeps.values()),
        "train_time_s": train_s,
    }
