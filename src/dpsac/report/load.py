"""Reading run directories, the report's only input: config.json, status.json, eval.csv, error.txt.

Nothing here imports the agents or JAX: a report can be made on any machine that has the files.
"""

from __future__ import annotations

import csv
import json
import math
from collections import Counter
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime
from pathlib import Path
from typing import Any

import numpy as np

from dpsac.config import ConfigError
from dpsac.sweep import SWEEP_DIR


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


def _read_json(path: Path) -> dict[str, Any]:
    try:
        obj = json.loads(path.read_text())
    except (OSError, ValueError):
        return {}
    return obj if isinstance(obj, dict) else {}


@dataclass(frozen=True)
class EvalCurve:
    """eval.csv as read: the steps, each evaluation's mean return, the bias diagnostic's columns, what went wrong."""

    steps: np.ndarray  # [evaluations] int64, increasing
    returns: np.ndarray  # [evaluations] float64
    bias: dict[str, np.ndarray]  # bias_* column -> [evaluations] float64 (NaN where the cell is empty)
    problems: list[str]


def _number(text: str) -> float:
    return float(text) if text != "" else math.nan


def read_eval_csv(path: Path) -> EvalCurve:
    """A torn last row (a run being written) is skipped and said; a step that appears twice keeps its last row
    and is said too."""
    problems: list[str] = []
    empty = EvalCurve(np.zeros(0, np.int64), np.zeros(0), {}, problems)
    if not path.exists():
        return empty
    with open(path, newline="") as f:
        rows = list(csv.reader(f))
    if not rows:
        return empty
    header = rows[0]
    if "step" not in header or "return_mean" not in header:
        problems.append(f"{path} has no step/return_mean columns; ignored")
        return empty
    i_step, i_ret = header.index("step"), header.index("return_mean")
    bias_cols = {name: i for i, name in enumerate(header) if name.startswith("bias")}
    by_step: dict[int, tuple[float, dict[str, float]]] = {}
    repeated: list[int] = []
    for n, row in enumerate(rows[1:], start=2):
        try:
            if len(row) != len(header):
                raise ValueError
            step, ret = int(float(row[i_step])), float(row[i_ret])
            extra = {name: _number(row[i]) for name, i in bias_cols.items()}
        except ValueError:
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
    cfg = _read_json(path / "config.json").get("config", {})
    status = _read_json(path / "status.json")
    rel = path.relative_to(root).parts  # (<env>, <label>, seed_<k>)
    label = rel[1]
    seed_text = rel[2].removeprefix("seed_")
    seed = int(cfg.get("seed", seed_text if seed_text.isdigit() else -1))
    state = str(status.get("state") or ("failed" if (path / "error.txt").exists() else "unknown"))
    if (path / "error.txt").exists() and state != "done":
        state = "failed"
    curve = read_eval_csv(path / "eval.csv")
    steps = curve.steps
    total = status.get("total_steps", cfg.get("total_steps"))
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
        d = _read_json(r.path / "config.json")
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
        train_s += float(_read_json(r.path / "status.json").get("train_time_s") or 0.0)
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
    events = Path(root) / SWEEP_DIR / "events.jsonl"
    lines = events.read_text().splitlines() if events.exists() else []
    for line in lines:
        try:
            e = json.loads(line)
        except ValueError:
            continue
        if e.get("event") == "sweep-start":
            sweeps[e["sweep"]] = {"id": e["sweep"], "argv": e.get("argv"), "start": e.get("time"), "end": None}
        elif e.get("event") == "sweep-end" and e.get("sweep") in sweeps:
            sweeps[e["sweep"]]["end"] = e.get("time")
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
