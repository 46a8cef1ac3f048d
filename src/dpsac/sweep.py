"""The paper's experiment grid, algorithms x tasks x seeds (x variants), on local worker processes or on Ray.

Every run of the grid is one ``dpsac.train`` call in a process of its own: XLA reads its threading flags once,
when JAX is first imported, so a run pinned to one core must start in a fresh process. With ``population=N``
the seeds of each configuration are trained N at a time in one process instead, as one
``dpsac.train.train_population`` call (their networks stacked): on a GPU that batches their updates, on a
CPU one run per core is usually faster. A sweep is
restartable: run it again with the same arguments and it skips the runs whose status.json says done, resumes
the others from their checkpoints and starts those never started. One failing run is recorded (error.txt in
its run directory) and the others go on. The sweep keeps its own records beside the runs it trains:

<out>/_sweep/
  manifest.json       every run a sweep into <out> has planned, so that --status lists those not yet started
  events.jsonl        one JSON line per event: a sweep's start and end, each run skipped, started (fresh,
                      restart or resume), done, failed or interrupted
  logs/<run>.log      each run's own output (its log lines, warnings), appended attempt after attempt; a
                      population's output goes to its first member's log (its start events name the log)
  locks/<run>.lock    held (flock) by the process training the run: it tells a running run from a stopped one,
                      and keeps two sweeps from training the same run
"""

from __future__ import annotations

import contextlib
import dataclasses
import fcntl
import importlib.util
import itertools
import json
import logging
import multiprocessing
import multiprocessing.connection
import os
import platform
import re
import signal
import sys
import time
import traceback
import types
import typing
import uuid
from collections import deque
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from dpsac import runs
from dpsac.config import ALGOS, IMPLS, LABEL_PATTERN, Config, ConfigError, resolve
from dpsac.envs import make_env

SWEEP_DIR = "_sweep"
ERROR_FILE = "error.txt"
Backend = Literal["local", "ray"]
BACKENDS: tuple[str, ...] = get_args(Backend)

# The grid of the paper's section 6; its settings are Table 1's, which are Config's defaults.
PRESETS: dict[str, dict[str, tuple[Any, ...]]] = {
    "paper": {
        "algos": ("dpsac", "sac", "td3"),
        "envs": ("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"),
        "seeds": (0, 1, 2, 3, 4),
    }
}
# Keys a --set or a variant may not change: the grid sets them (and --cpus-per-run sets the threads).
GRID_KEYS: dict[str, str] = {
    "algo": "--algos",
    "env": "--envs",
    "seed": "--seeds",
    "out": "--out",
    "label": "--variants",
    "impl": "--impls",
    "threads": "--cpus-per-run",
}
_TRUE, _FALSE = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}


# --- overrides: `key=value` text checked against Config's field types


def _config_fields() -> dict[str, Any]:
    hints = typing.get_type_hints(Config)
    return {f.name: hints[f.name] for f in dataclasses.fields(Config)}


def check_key(key: str) -> None:
    """A key an override may set: a Config field the grid does not set."""
    fields = _config_fields()
    if key not in fields:
        allowed = ", ".join(k for k in fields if k not in GRID_KEYS)
        raise ConfigError(f"unknown configuration key {key!r}; allowed: {allowed}")
    if key in GRID_KEYS:
        raise ConfigError(f"{key} is set by the sweep's {GRID_KEYS[key]}, not by an override")


def parse_value(key: str, text: str) -> Any:
    """``text`` as a value of Config field ``key``; ConfigError naming the key, the value and what is allowed."""
    check_key(key)
    tp = _config_fields()[key]
    if get_origin(tp) in (typing.Union, types.UnionType):
        if text.strip().lower() in ("none", "null"):
            return None  # the "resolved per task or algorithm" default
        tp = next(a for a in get_args(tp) if a is not type(None))
    bad = f"{key}={text!r} is invalid: must be "
    if get_origin(tp) is Literal:
        if text not in get_args(tp):
            raise ConfigError(bad + "one of " + ", ".join(get_args(tp)))
        return text
    if tp is bool:
        if text.lower() not in _TRUE | _FALSE:
            raise ConfigError(bad + "true or false")
        return text.lower() in _TRUE
    if get_origin(tp) is tuple:
        # widths as "64,64" or "64 64": a comma inside --variants' lists is read the same way
        parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
        if not parts or not all(re.fullmatch(r"[+-]?\d+", p) for p in parts):
            raise ConfigError(bad + "integers separated by commas or spaces")
        return tuple(int(p) for p in parts)
    if tp is int:
        if not re.fullmatch(r"[+-]?\d+", text.strip().replace("_", "")):
            raise ConfigError(bad + "an integer")
        return int(text.strip().replace("_", ""))
    if tp is float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(bad + "a number") from None
    return text


def parse_assignment(item: str) -> tuple[str, Any]:
    key, sep, text = item.partition("=")
    key = key.strip().replace("-", "_")
    if not sep or not key:
        raise ConfigError(f"override {item!r} is invalid: must be key=value, e.g. select=max-logp")
    return key, parse_value(key, text)


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``--set key=value`` items as typed Config values; a key given twice keeps the last value."""
    return dict(parse_assignment(item) for item in items)


@dataclass(frozen=True)
class Variant:
    """One arm of an ablation: its name becomes the runs' label (their directory's algo part)."""

    name: str
    overrides: Mapping[str, Any] = field(default_factory=dict)


def parse_variant(text: str) -> Variant:
    """``name=key=value,key=value`` (or a bare ``name``, the unchanged configuration under that label).

    A comma starts a new assignment only where ``key=`` follows it, so ``hidden=64,64`` stays one value.
    """
    name, _, rest = text.partition("=")
    if LABEL_PATTERN.fullmatch(name) is None:
        raise ConfigError(
            f"variant name {name!r} is invalid: must be letters, digits, '.', '_' or '-', "
            "starting with a letter or digit"
        )
    items: list[str] = []
    for piece in rest.split(",") if rest else []:
        if "=" in piece or not items:
            items.append(piece)
        else:
            items[-1] += "," + piece
    try:
        return Variant(name, parse_overrides(items))
    except ConfigError as e:
        raise ConfigError(f"variant {name!r}: {e}") from None


# --- the grid


def run_name(cfg: Config) -> str:
    """``<env>/<label>/seed_<k>``: the run directory relative to the sweep's out."""
    return runs.run_dir_for(cfg.out, cfg).relative_to(cfg.out).as_posix()


@dataclass(frozen=True)
class Plan:
    """The runs of one sweep, in the order they start, and where the sweep keeps its records."""

    out: Path
    configs: tuple[Config, ...]
    cpus_per_run: int = 1
    population: int = 1  # seeds of one configuration trained together in one process

    @property
    def records(self) -> Path:
        return self.out / SWEEP_DIR


def _unique(name: str, values: Sequence[Any]) -> None:
    repeated = sorted({str(v) for v in values if list(values).count(v) > 1})
    if repeated:
        raise ConfigError(f"{name} repeats {', '.join(repeated)}: give each once")


def plan(
    *,
    out: str | os.PathLike[str],
    algos: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    preset: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    variants: Sequence[Variant] = (),
    impls: Sequence[str] = ("dpsac",),
    cpus_per_run: int = 1,
    population: int = 1,
) -> Plan:
    """The grid as configurations; ConfigError (before anything is written) for bad input.

    A preset gives the axes not given. With variants each (algo, variant) pair is one label: the variant's
    name when there is one algo, else ``<algo>-<name>``. Every run's configuration without its variant's
    overrides is validated here; a variant's own values are checked when its runs start, so that one bad arm of
    an ablation fails its runs (recorded) and not the sweep. ``impls``: who trains each configuration (dpsac,
    or sb3 for Stable-Baselines3's, labelled sb3-<label>). ``population``: how many seeds of one configuration
    a worker trains together (see ``populations``).
    """
    if preset is not None:
        if preset not in PRESETS:
            raise ConfigError(f"preset={preset!r} is invalid: must be one of {', '.join(PRESETS)}")
        algos = PRESETS[preset]["algos"] if algos is None else algos
        envs = PRESETS[preset]["envs"] if envs is None else envs
        seeds = PRESETS[preset]["seeds"] if seeds is None else seeds
    if algos is None or envs is None or seeds is None:
        raise ConfigError("a sweep needs --algos, --envs and --seeds (or --preset paper for the paper's grid)")
    for name, values in (("algos", algos), ("envs", envs), ("seeds", seeds)):
        if not values:
            raise ConfigError(f"{name} is empty: give at least one")
        _unique(name, values)
    for a in algos:
        if a not in ALGOS:
            raise ConfigError(f"algo={a!r} is invalid: must be one of {', '.join(ALGOS)}")
    _unique("variants", [v.name for v in variants])
    _unique("impls", impls)
    for impl in impls:
        if impl not in IMPLS:
            raise ConfigError(f"impl={impl!r} is invalid: must be one of {', '.join(IMPLS)}")
    if not isinstance(cpus_per_run, int) or cpus_per_run < 1:
        raise ConfigError(f"cpus_per_run={cpus_per_run!r} is invalid: must be a positive integer")
    if not isinstance(population, int) or isinstance(population, bool) or population < 1:
        raise ConfigError(f"population={population!r} is invalid: must be a positive integer")
    for key in [*(overrides or {}), *(k for v in variants for k in v.overrides)]:
        check_key(key)
    out_path = Path(out)
    runs.check_writable(out_path)
    for env_id in envs:  # an unknown or discrete task is bad input for the sweep, before any run is written
        probe, _ = make_env(env_id)
        probe.close()
    base: dict[str, Any] = {**(overrides or {}), "out": str(out_path), "threads": cpus_per_run}
    configs: list[Config] = []
    # seed-major: a sweep stopped early has every algorithm on every task at the same seeds, comparable
    for seed in seeds:
        for env in envs:
            for algo in algos:
                arms: Sequence[Variant | None] = variants or [None]
                for variant, impl in itertools.product(arms, impls):
                    label = None
                    if variant is not None:
                        label = variant.name if len(algos) == 1 else f"{algo}-{variant.name}"
                        label = f"sb3-{label}" if impl == "sb3" else label
                    cfg = Config(algo=algo, env=env, seed=seed, label=label, impl=impl, **base)  # type: ignore[arg-type]
                    resolve(cfg)  # the grid and --set: a bad value here is bad for the whole sweep
                    if variant is not None:
                        cfg = cfg.replace(**variant.overrides)
                    configs.append(cfg)
    return Plan(out_path, tuple(configs), cpus_per_run, population)


def _without_seed(cfg: Config) -> str:
    """What a population's members share: the whole configuration but the seed."""
    return json.dumps({k: v for k, v in cfg.to_dict().items() if k != "seed"}, sort_keys=True, default=str)


def populations(configs: Sequence[Config], size: int) -> list[list[Config]]:
    """``configs`` as the units a worker trains: the seeds of each configuration ``size`` at a time.

    Members of one unit differ in their seed alone, in the order the configs come (the plan's: --seeds' order).
    Units go by round: the first ``size`` seeds of every configuration, then the next, as a seed-major plan
    does with single runs. ``size=1``: every config alone, in its order.
    """
    if size == 1:
        return [[cfg] for cfg in configs]
    by_key: dict[str, list[Config]] = {}
    for cfg in configs:
        by_key.setdefault(_without_seed(cfg), []).append(cfg)
    chunks = [[members[i : i + size] for i in range(0, len(members), size)] for members in by_key.values()]
    return [c[r] for r in range(max(map(len, chunks), default=0)) for c in chunks if r < len(c)]


# --- the sweep's records


def _now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%S%z")


def _record_name(name: str) -> str:
    return name.replace("/", "__")


def log_event(records: Path, event: str, **fields: Any) -> None:
    """Append one JSON line; a single O_APPEND write, so lines from concurrent workers never interleave."""
    records.mkdir(parents=True, exist_ok=True)
    line = json.dumps({"time": _now(), "event": event, **fields}) + "\n"
    fd = os.open(records / "events.jsonl", os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    try:
        os.write(fd, line.encode())
    finally:
        os.close(fd)


def read_events(out: str | os.PathLike[str]) -> list[dict[str, Any]]:
    path = Path(out) / SWEEP_DIR / "events.jsonl"
    if not path.exists():
        return []
    return [json.loads(ln) for ln in path.read_text().splitlines() if ln.strip()]


def _update_manifest(p: Plan) -> None:
    path = p.records / "manifest.json"
    manifest: dict[str, Any] = {"runs": {}}
    with contextlib.suppress(OSError, ValueError):
        manifest = runs.read_json(path)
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
def _run_lock(records: Path, name: str) -> Iterator[bool]:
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


def _read_status(run_dir: Path) -> dict[str, Any]:
    with contextlib.suppress(OSError, ValueError):
        status = runs.read_json(run_dir / "status.json")
        if isinstance(status, dict):
            return status
    return {}


def _first_line(text: str | None) -> str | None:
    return text.strip().splitlines()[0] if text and text.strip() else None


def run_status(out: Path, name: str, total_steps: int | None = None) -> RunStatus:
    """done / running / interrupted (stopped, resumable) / failed / pending, from the files alone.

    ``total_steps`` is what the sweep asks for; a run done at fewer steps is resumable, not done.
    """
    run_dir = out / name
    status = _read_status(run_dir)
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
        text = error_path.read_text() if error_path.exists() else None
        return make("failed", _first_line(text) or status.get("error") or str(state))
    if status or runs.find_checkpoint(run_dir) is not None:
        return make("interrupted")
    return make("pending")


def statuses(out: str | os.PathLike[str]) -> list[RunStatus]:
    """Every run a sweep planned into ``out`` and every run directory found there, sorted by name."""
    root = Path(out)
    if not root.is_dir():
        raise ConfigError(f"status: {str(root)!r} is not a directory")
    planned: dict[str, int | None] = {}
    with contextlib.suppress(OSError, ValueError):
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
        lines.append(line + (f"  {r.error}" if r.error else ""))
    counts = {s: sum(r.state == s for r in rows) for s in get_args(RunState)}
    lines.append(f"{len(rows)} runs: " + ", ".join(f"{n} {s}" for s, n in counts.items()))
    return "\n".join(lines)


# --- one run, in a process of its own


Result = Literal["done", "skipped", "failed", "interrupted", "busy"]


@dataclass(frozen=True)
class Outcome:
    name: str
    result: Result
    mode: str | None = None  # fresh, restart (an unfinished run without a checkpoint) or resume
    step: int | None = None
    last_eval: float | None = None
    error: str | None = None
    seconds: float = 0.0


def _log_path(records: Path, name: str) -> Path:
    return records / "logs" / f"{_record_name(name)}.log"


def _take_over_process(log_path: Path, cores: list[int] | None) -> None:
    """This process's stdout, stderr and INFO log lines appended to ``log_path``; pinned to ``cores``."""
    log_path.parent.mkdir(parents=True, exist_ok=True)
    log_fd = os.open(log_path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
    sys.stdout.flush()
    sys.stderr.flush()
    os.dup2(log_fd, 1)
    os.dup2(log_fd, 2)
    os.close(log_fd)
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(logging.Formatter("%(asctime)s [dpsac] %(message)s"))
    logger = logging.getLogger("dpsac")
    logger.handlers[:] = [handler]
    logger.setLevel(logging.INFO)
    logger.propagate = False
    if cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cores)
    # several runs share a GPU in a sweep: JAX's default of taking 75% of its memory per process would not fit
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")


def _record_crash(cfg: Config, sweep_id: str, why: str, log: Path | None = None) -> Outcome:
    """A worker that died without reporting (a signal, the OOM killer, a lost Ray node): say so in its run.

    ``log``: the worker's log, where it is not the run's own (a population's).
    """
    name = run_name(cfg)
    run_dir = runs.run_dir_for(cfg.out, cfg)
    error = f"WorkerDied: {why}"
    log = log or _log_path(Path(cfg.out) / SWEEP_DIR, name)
    run_dir.mkdir(parents=True, exist_ok=True)
    runs.atomic_write_bytes(
        run_dir / ERROR_FILE, f"{error}\n\nrun {name}, sweep {sweep_id}, {_now()}; its log: {log}\n".encode()
    )
    log_event(Path(cfg.out) / SWEEP_DIR, "failed", sweep=sweep_id, run=name, error=error)
    return Outcome(name, "failed", error=error)


# --- a unit of a sweep: one run, or a population (the seeds of one configuration in one process)


def run_unit(cfg_dicts: list[dict[str, Any]], sweep_id: str, cores: list[int] | None = None) -> list[dict[str, Any]]:
    """Train one unit of a sweep, a run or a population (configurations that differ in their seed alone):
    the body of a local worker process or of a Ray task.

    It takes over the process (its stdout and stderr go to the first member's log, its CPU affinity is set),
    so it is only called in a process started for it. Returns each member's ``Outcome`` as a dict (plain
    data, for pipes and Ray), in the members' order.
    """
    cfgs = [Config.from_dict(d) for d in cfg_dicts]
    records = Path(cfgs[0].out) / SWEEP_DIR
    log_path = _log_path(records, run_name(cfgs[0]))
    _take_over_process(log_path, cores)
    return [dataclasses.asdict(o) for o in _train_population_locked(cfgs, records, sweep_id, cores, log_path)]


def _train_population_locked(
    cfgs: Sequence[Config], records: Path, sweep_id: str, cores: list[int] | None, log_path: Path
) -> list[Outcome]:
    """Train a unit's members under their locks; one locked elsewhere (busy) or done is left out.

    The others are trained in as few populations as their checkpoints allow (``_resume_groups``), one after
    the other; after an interruption the rest are left as they are.
    """
    outcomes: dict[str, Outcome] = {}
    with contextlib.ExitStack() as locks:
        todo: list[Config] = []
        for cfg in cfgs:
            name = run_name(cfg)
            if not locks.enter_context(_run_lock(records, name)):
                outcomes[name] = Outcome(name, "busy", error="another process is training it")
                continue
            status = _read_status(runs.run_dir_for(cfg.out, cfg))
            if status.get("state") == "done" and int(status.get("step") or 0) >= cfg.total_steps:
                outcomes[name] = Outcome(name, "skipped", step=status.get("step"), last_eval=status.get("last_eval"))
                continue
            todo.append(cfg)
        stopped = False
        for members, resume in _resume_groups(todo):
            if stopped:  # interrupted: the members not begun yet are left as they are, as a sweep's queued runs
                outcomes.update({run_name(c): Outcome(run_name(c), "interrupted") for c in members})
                continue
            try:
                got = _train_members(members, resume, records, sweep_id, cores, log_path, alone=len(cfgs) == 1)
            except KeyboardInterrupt:  # outside the training itself (which records its own)
                got = [Outcome(run_name(c), "interrupted") for c in members]
            outcomes.update({o.name: o for o in got})
            stopped = any(o.result == "interrupted" for o in got)
    return [outcomes[run_name(c)] for c in cfgs]


def _resume_groups(cfgs: Sequence[Config]) -> list[tuple[list[Config], bool]]:
    """The populations ``cfgs`` are trained as, in order, each with whether it resumes.

    A population resumes all its seeds at one checkpoint step (``Trainer._resume_step``), so members with a
    checkpoint go together where their checkpoints share a step past 0 (else each would lose its progress);
    members without one start afresh together, after them.
    """
    resumable: list[tuple[list[Config], set[int]]] = []
    fresh: list[Config] = []
    for cfg in cfgs:
        run_dir = runs.run_dir_for(cfg.out, cfg)
        if runs.find_checkpoint(run_dir) is None:
            fresh.append(cfg)
            continue
        steps = runs.resumable_steps(runs.checkpoint_steps(run_dir))  # as the population will count them
        for members, common in resumable:
            if max(common & steps, default=0) > 0:
                members.append(cfg)
                common.intersection_update(steps)
                break
        else:
            resumable.append(([cfg], steps))
    return [(members, True) for members, _ in resumable] + ([(fresh, False)] if fresh else [])


def _append_log_line(path: Path, line: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "a") as f:
        f.write(f"{time.strftime('%Y-%m-%d %H:%M:%S')} [dpsac] {line}\n")


def _train_members(
    cfgs: list[Config],
    resume: bool,
    records: Path,
    sweep_id: str,
    cores: list[int] | None,
    log_path: Path,
    alone: bool,
) -> list[Outcome]:
    """One ``train_population`` call: each member's start and end recorded as a run's alone are.

    ``alone``: the unit is one run (not a population), whose records stay as they always were.
    """
    seeds = [c.seed for c in cfgs]
    names = [run_name(c) for c in cfgs]
    run_dirs = [runs.run_dir_for(c.out, c) for c in cfgs]
    # a population's start events also name its seeds and its log (a run alone logs to its own)
    extra = {} if alone else {"population": seeds, "log": log_path.relative_to(records).as_posix()}
    modes: list[str] = []
    reached: list[int] = []  # where each stopped; a resume continues from its last checkpoint
    for name, run_dir in zip(names, run_dirs, strict=True):
        mode = "resume" if resume else ("restart" if run_dir.exists() and any(run_dir.iterdir()) else "fresh")
        modes.append(mode)
        (run_dir / ERROR_FILE).unlink(missing_ok=True)
        reached.append(int(_read_status(run_dir).get("step") or 0))
        log_event(
            records,
            "start",
            sweep=sweep_id,
            run=name,
            mode=mode,
            reached=reached[-1],
            pid=os.getpid(),
            host=platform.node(),
            cores=cores,
            **extra,
        )
        if _log_path(records, name) != log_path:  # a member's own log points to the population's
            _append_log_line(
                _log_path(records, name),
                f"sweep {sweep_id}: {mode} {name} in a population of seeds {seeds}; its output is in {log_path}",
            )
    if not alone:
        logging.getLogger("dpsac").info("sweep %s: a population of seeds %s, output here:", sweep_id, seeds)
    for mode, name, r in zip(modes, names, reached, strict=True):
        logging.getLogger("dpsac").info("sweep %s: %s %s (it had reached step %d)", sweep_id, mode, name, r)
    t0 = time.monotonic()
    try:
        from dpsac.train import train_population

        # no checkpoint: nothing to continue, so a leftover directory (killed before its first
        # checkpoint, or a failed start) is cleared rather than appended to
        train_population(cfgs[0], seeds, resume=resume, overwrite=not resume, progress=False)
    except BaseException as e:  # recorded for each member; the sweep goes on
        tb = traceback.format_exc()
        traceback.print_exc()
        seconds = time.monotonic() - t0
        return [
            _member_end(e, tb, name, run_dir, mode, seeds, records, sweep_id, log_path, seconds, alone)
            for name, run_dir, mode in zip(names, run_dirs, modes, strict=True)
        ]
    seconds = time.monotonic() - t0
    outcomes = []
    for name, run_dir, mode in zip(names, run_dirs, modes, strict=True):
        status = _read_status(run_dir)
        log_event(records, "done", sweep=sweep_id, run=name, step=status.get("step"), seconds=round(seconds, 1))
        outcomes.append(Outcome(name, "done", mode, status.get("step"), status.get("last_eval"), None, seconds))
    return outcomes


def _member_end(
    e: BaseException,
    tb: str,
    name: str,
    run_dir: Path,
    mode: str,
    seeds: list[int],
    records: Path,
    sweep_id: str,
    log_path: Path,
    seconds: float,
    alone: bool,
) -> Outcome:
    """How one member ended when its population raised ``e``, by its own status.json.

    DivergenceError: some members diverged (failed) and the others finished (done).
    """
    from dpsac.train import DivergenceError

    status = _read_status(run_dir)
    state, step, last_eval = status.get("state"), status.get("step"), status.get("last_eval")
    if state == "done" and isinstance(e, DivergenceError):
        log_event(records, "done", sweep=sweep_id, run=name, step=step, seconds=round(seconds, 1))
        return Outcome(name, "done", mode, step, last_eval, None, seconds)
    if state != "diverged" and (isinstance(e, KeyboardInterrupt) or state == "interrupted"):
        log_event(records, "interrupted", sweep=sweep_id, run=name, step=step)
        return Outcome(name, "interrupted", mode, step, last_eval, None, seconds)
    error = f"{type(e).__name__}: {e}"
    if state == "diverged":
        where = str(run_dir / "divergence.json")
        # DivergenceError joins its members' "run diverged at step ..." with "; " (found inside each, too)
        parts = re.split(r"; (?=run diverged at step )", str(e)) if isinstance(e, DivergenceError) else []
        mine = [part for part in parts if where in part]
        error = f"DivergenceError: {mine[0] if mine else f'run diverged at step {step}; diagnostics in {where}'}"
    run_dir.mkdir(parents=True, exist_ok=True)
    where = f"in a population of seeds {seeds}, sweep {sweep_id}, {_now()}; its log: {log_path}"
    if alone:  # a run alone: its log is its own, named after it
        where = f"sweep {sweep_id}, {_now()}"
    runs.atomic_write_bytes(run_dir / ERROR_FILE, f"{error}\n\nrun {name}, {where}\n\n{tb}".encode())
    log_event(records, "failed", sweep=sweep_id, run=name, step=step, error=error)
    return Outcome(name, "failed", mode, step, last_eval, error, seconds)


def _record_population_crash(cfgs: Sequence[Config], sweep_id: str, why: str) -> list[Outcome]:
    """A population's worker died without reporting: each member it had not finished is recorded as crashed.

    What it had finished (its end in this sweep's events), skipped (done) or left to another process stays so.
    """
    out = Path(cfgs[0].out)
    log = _log_path(out / SWEEP_DIR, run_name(cfgs[0]))
    ended = {
        e["run"]: e
        for e in read_events(out)
        if e.get("sweep") == sweep_id and e.get("event") in ("done", "failed", "interrupted")
    }
    outcomes = []
    for cfg in cfgs:
        name = run_name(cfg)
        st = run_status(out, name, cfg.total_steps)
        if name in ended:
            end = ended[name]
            outcomes.append(Outcome(name, end["event"], step=end.get("step"), error=end.get("error")))
        elif st.state == "done":
            outcomes.append(Outcome(name, "skipped", step=st.step, last_eval=st.last_eval))
        elif st.state == "running":
            outcomes.append(Outcome(name, "busy", error="another process is training it"))
        else:
            outcomes.append(_record_crash(cfg, sweep_id, why, log))
    return outcomes


def _record_unit_crash(unit: Sequence[Config], sweep_id: str, why: str) -> list[Outcome]:
    return [_record_crash(unit[0], sweep_id, why)] if len(unit) == 1 else _record_population_crash(unit, sweep_id, why)


# --- backends


class _Terminated(Exception):
    """SIGTERM reached the sweep: pass it on to the runs (they checkpoint and stop), then stop."""


def _raise_terminated(signum: int, frame: Any) -> None:
    raise _Terminated


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def _local_worker(cfg_dicts: list[dict[str, Any]], sweep_id: str, cores: list[int], conn: Any) -> None:
    # until training installs its own handler (checkpoint, then stop), SIGTERM stops the run like Ctrl-C
    signal.signal(signal.SIGTERM, _interrupt)
    conn.send(run_unit(cfg_dicts, sweep_id, cores))
    conn.close()


def core_slots(workers: int | None, cpus_per_run: int) -> list[list[int]]:
    """The cores of each local worker: distinct cores while they last, then shared round-robin."""
    cores = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else list(range(os.cpu_count() or 1))
    n = workers if workers is not None else max(1, len(cores) // cpus_per_run)
    return [[cores[(i * cpus_per_run + j) % len(cores)] for j in range(cpus_per_run)] for i in range(n)]


def _describe_start(unit: Sequence[Config]) -> str:
    if len(unit) == 1:
        return f"start {run_name(unit[0])}"
    log = _log_path(Path(SWEEP_DIR), run_name(unit[0])).as_posix()
    return f"start {', '.join(run_name(c) for c in unit)} as one population (its log: {log})"


def _run_local(
    units: Sequence[list[Config]], sweep_id: str, slots: list[list[int]], report: Callable[[str], None]
) -> list[Outcome]:
    """Each unit (one run, or a population: see ``populations``) in a worker process of its own."""
    ctx = multiprocessing.get_context("spawn")  # a fresh interpreter: JAX not yet imported, so threads apply
    queue = deque(units)
    active: dict[int, tuple[Any, Any, list[Config]]] = {}
    outcomes: list[Outcome] = []

    def collect(slot: int) -> None:
        proc, conn, unit = active.pop(slot)
        proc.join()
        if conn.poll():
            got = [Outcome(**d) for d in conn.recv()]
        else:
            code = proc.exitcode
            why = f"signal {signal.Signals(-code).name}" if code is not None and code < 0 else f"exit code {code}"
            got = _record_unit_crash(unit, sweep_id, f"its worker process ended with {why} before reporting")
        conn.close()
        for outcome in got:
            outcomes.append(outcome)
            report(_describe(outcome))

    previous = signal.signal(signal.SIGTERM, _raise_terminated)
    try:
        while queue or active:
            for slot in range(len(slots)):
                if slot not in active and queue:
                    unit = queue.popleft()
                    receiver, sender = ctx.Pipe(duplex=False)
                    dicts = [c.to_dict() for c in unit]
                    proc = ctx.Process(target=_local_worker, args=(dicts, sweep_id, slots[slot], sender))
                    proc.start()
                    sender.close()
                    active[slot] = (proc, receiver, unit)
                    report(f"{_describe_start(unit)} on core(s) {','.join(map(str, slots[slot]))}")
            sentinels = {proc.sentinel: slot for slot, (proc, _, _) in active.items()}
            for ready in multiprocessing.connection.wait(list(sentinels)):
                collect(sentinels[ready])
    except (KeyboardInterrupt, _Terminated):
        # Ctrl-C reached the workers too (one process group); SIGTERM is passed on. Each checkpoints and stops.
        for proc, _, _ in active.values():
            with contextlib.suppress(OSError):
                os.kill(proc.pid, signal.SIGTERM)
        report("stopping: the running runs checkpoint and stop; rerun the same command to continue")
        for slot in list(active):
            active[slot][0].join(timeout=120)
            if active[slot][0].is_alive():
                active[slot][0].kill()
            collect(slot)
        outcomes.extend(Outcome(run_name(c), "interrupted") for unit in queue for c in unit)
    finally:
        signal.signal(signal.SIGTERM, previous)
    return outcomes


def _check_ray_installed() -> None:
    # looked up, not imported: Ray reads the environment that makes a local Ray bind to loopback at import
    if importlib.util.find_spec("ray") is None:
        raise ConfigError("backend='ray' needs Ray, which is not installed: pip install 'dpsac[ray]'")


def _ray_connect(address: str | None) -> Any:
    """Join the cluster at ``address``, or start a private one on loopback; ConfigError when that fails."""
    _check_ray_installed()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage reports leave the machine
    if not address:
        # A private single-machine Ray that binds to loopback only: Ray does so where its clusters are off (its
        # default on macOS and Windows), and ray.init's _node_ip_address cannot, as it turns 127.0.0.1 into the
        # machine's address. Ray reads this when first imported, so in a process that imported it already
        # the local Ray listens on the machine's address instead.
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    import ray

    try:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(include_dashboard=False, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ConfigError(f"address={address!r} is invalid: cannot start or reach a Ray cluster ({e})") from None
    return ray


def _run_ray(
    ray: Any,
    units: Sequence[list[Config]],
    sweep_id: str,
    cpus_per_run: int,
    gpus_per_run: float,
    report: Callable[[str], None],
) -> list[Outcome]:
    outcomes: list[Outcome] = []
    resources = ray.cluster_resources()
    report(
        f"ray: {resources.get('CPU', 0):.0f} CPUs, {resources.get('GPU', 0):.0f} GPUs; "
        f"this node at {ray.util.get_node_ip_address()}"
    )
    # max_calls=1: each run (or population) gets a fresh worker process, so its JAX threading and device
    # settings apply
    task = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_calls=1)(run_unit)
    pending = {task.remote([c.to_dict() for c in unit], sweep_id): unit for unit in units}
    n_runs = sum(map(len, units))
    what = f"{n_runs} runs" if n_runs == len(units) else f"{n_runs} runs in {len(units)} tasks (populations)"
    report(f"ray: {what} submitted, {cpus_per_run} CPU(s) and {gpus_per_run} GPU(s) each")
    try:
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            unit = pending.pop(ref)
            try:
                got = [Outcome(**d) for d in ray.get(ref)]
            except ray.exceptions.RayError as e:
                got = _record_unit_crash(unit, sweep_id, f"its Ray task failed: {_first_line(str(e))}")
            for outcome in got:
                outcomes.append(outcome)
                report(_describe(outcome))
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)  # a KeyboardInterrupt in the task: it writes its status and stops
        outcomes.extend(Outcome(run_name(c), "interrupted") for unit in pending.values() for c in unit)
        report("stopping: rerun the same command to continue")
    return outcomes


def _describe(o: Outcome) -> str:
    ev = "" if o.last_eval is None else f", last eval {o.last_eval:.1f}"
    if o.result == "done":
        return f"done {o.name} ({o.mode}, step {o.step}{ev}, {o.seconds:.0f} s)"
    if o.result == "failed":
        return f"FAILED {o.name}: {o.error}"
    if o.result == "interrupted":
        return f"interrupted {o.name} at step {o.step}"
    return f"{o.result} {o.name}" + (f": {o.error}" if o.error else "")


# --- the sweep


@dataclass(frozen=True)
class SweepResult:
    out: Path
    outcomes: tuple[Outcome, ...]

    def count(self, result: Result) -> int:
        return sum(o.result == result for o in self.outcomes)

    @property
    def exit_code(self) -> int:
        if self.count("failed"):
            return 1
        return 130 if self.count("interrupted") else 0

    def summary(self) -> str:
        labels: dict[Result, str] = {
            "done": "trained to the end now",
            "skipped": "already done (skipped)",
            "failed": "failed",
            "interrupted": "interrupted",
            "busy": "being trained by another process",
        }
        parts = [f"{self.count(r)} {text}" for r, text in labels.items() if self.count(r) or r in ("done", "failed")]
        lines = [f"sweep of {len(self.outcomes)} runs into {self.out}: " + ", ".join(parts)]
        for o in self.outcomes:
            if o.result == "failed":
                lines.append(f"  failed: {o.name}: {o.error} (details: {self.out / o.name / ERROR_FILE})")
        if self.count("interrupted") or self.count("failed"):
            lines.append("rerun the same command to resume the unfinished runs")
        return "\n".join(lines)


def check_backend(
    backend: str = "local", workers: int | None = None, address: str | None = None, gpus_per_run: float = 0.0
) -> None:
    """ConfigError for options that do not fit the backend, or for Ray where it is not installed."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend={backend!r} is invalid: must be one of {', '.join(BACKENDS)}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers={workers!r} is invalid: must be a positive integer")
    if not (isinstance(gpus_per_run, int | float) and gpus_per_run >= 0):
        raise ConfigError(f"gpus_per_run={gpus_per_run!r} is invalid: must be a non-negative number")
    if backend == "local" and (address is not None or gpus_per_run):
        raise ConfigError("--address and --gpus-per-run are for --backend ray")
    if backend == "ray" and workers is not None:
        raise ConfigError("--workers is for --backend local (Ray places runs by their --cpus-per-run)")
    if backend == "ray":
        _check_ray_installed()


def describe(p: Plan) -> str:
    """What a sweep of this plan would do with each run, from the files alone (--dry-run)."""
    lines = []
    for cfg in p.configs:
        st = run_status(p.out, run_name(cfg), cfg.total_steps)
        if st.state in ("done", "running", "pending"):
            what = {"done": "skip (done)", "running": "skip (another process is training it)", "pending": "start"}
            lines.append(f"{st.name}: {what[st.state]}")
            continue
        resumable = runs.find_checkpoint(runs.run_dir_for(cfg.out, cfg)) is not None
        what_now = f"resume from its checkpoint (step {st.step} reached)" if resumable else "start again"
        lines.append(f"{st.name}: {what_now}" + (f"; it failed: {st.error}" if st.state == "failed" else ""))
    if p.population > 1:
        todo = [c for c in p.configs if run_status(p.out, run_name(c), c.total_steps).state not in ("done", "running")]
        for unit in populations(todo, p.population):
            if len(unit) > 1:
                lines.append(f"one population, in one process: {', '.join(run_name(c) for c in unit)}")
    lines.append(f"{len(p.configs)} runs into {p.out}")
    return "\n".join(lines)


def run(
    p: Plan,
    *,
    backend: Backend = "local",
    workers: int | None = None,
    address: str | None = None,
    gpus_per_run: float = 0.0,
    report: Callable[[str], None] | None = None,
) -> SweepResult:
    """Train every run of the plan not yet done: finished runs are skipped, unfinished ones resumed."""
    say = report or (lambda line: print(f"[dpsac sweep] {line}", file=sys.stderr, flush=True))
    check_backend(backend, workers, address, gpus_per_run)
    ray = _ray_connect(address) if backend == "ray" else None  # a cluster out of reach: nothing written yet
    try:
        return _sweep(p, ray, workers, gpus_per_run, say)
    finally:
        if ray is not None:
            ray.shutdown()


def _sweep(p: Plan, ray: Any, workers: int | None, gpus_per_run: float, say: Callable[[str], None]) -> SweepResult:
    sweep_id = f"{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}"
    _update_manifest(p)
    backend = "local" if ray is None else "ray"
    extra = {"population": p.population} if p.population > 1 else {}
    log_event(p.records, "sweep-start", sweep=sweep_id, runs=len(p.configs), backend=backend, argv=sys.argv, **extra)

    todo: list[Config] = []
    outcomes: list[Outcome] = []
    for cfg in p.configs:
        st = run_status(p.out, run_name(cfg), cfg.total_steps)
        if st.state == "done":
            outcomes.append(Outcome(st.name, "skipped", step=st.step, last_eval=st.last_eval))
            log_event(p.records, "skip", sweep=sweep_id, run=st.name, step=st.step)
        elif st.state == "running":
            outcomes.append(Outcome(st.name, "busy", error="another process is training it"))
        else:
            todo.append(cfg)
    units = populations(todo, p.population)  # over the runs still to train, so that a rerun fills populations
    together = f", in {len(units)} processes (populations of up to {p.population} seeds)" if p.population > 1 else ""
    say(f"{len(p.configs)} runs: {len(outcomes)} done or running elsewhere, {len(todo)} to train{together}")
    if ray is not None:
        outcomes += _run_ray(ray, units, sweep_id, p.cpus_per_run, gpus_per_run, say)
    else:
        outcomes += _run_local(units, sweep_id, core_slots(workers, p.cpus_per_run), say)
    result = SweepResult(p.out, tuple(outcomes))
    log_event(p.records, "sweep-end", sweep=sweep_id, **{r: result.count(r) for r in get_args(Result)})
    return result
