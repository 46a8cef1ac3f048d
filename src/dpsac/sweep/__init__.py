"""The paper's experiment grid, algorithms x tasks x seeds (x variants), on local worker processes, Ray or Slurm.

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

import dataclasses
import os
import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Literal, get_args

from dpsac import runs
from dpsac.config import Config, ConfigError
from dpsac.sweep.backend import Runner
from dpsac.sweep.grid import (
    GRID_KEYS,
    PRESETS,
    SWEEP_DIR,
    Plan,
    Variant,
    check_key,
    parse_assignment,
    parse_overrides,
    parse_value,
    parse_variant,
    plan,
    populations,
)
from dpsac.sweep.local import LocalRunner
from dpsac.sweep.ray import RayRunner, check_ray_installed, ray_connect
from dpsac.sweep.records import (
    ERROR_FILE,
    RunState,
    RunStatus,
    format_status,
    log_event,
    read_events,
    run_name,
    run_status,
    run_statuses,
    update_manifest,
)
from dpsac.sweep.slurm import SlurmOptions, SlurmRunner, check_slurm, run_job_states
from dpsac.sweep.unit import Outcome, Result, run_unit

Backend = Literal["local", "ray", "slurm"]


def statuses(out: str | os.PathLike[str]) -> list[RunStatus]:
    """Every run a sweep planned into ``out`` or found there, with its Slurm job's state where it has one."""
    jobs = run_job_states(Path(out))
    return [dataclasses.replace(r, slurm=jobs[r.name]) if r.name in jobs else r for r in run_statuses(out)]


BACKENDS: tuple[str, ...] = get_args(Backend)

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
            "busy": "being trained by another process (or queued in Slurm)",
            "submitted": "submitted to Slurm (follow them with dpsac sweep --status)",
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
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    gpus_per_run: float = 0.0,
    slurm: SlurmOptions | None = None,
) -> None:
    """ConfigError for options that do not fit the backend, or for Ray where it is not installed."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend={backend!r} is invalid: must be one of {', '.join(BACKENDS)}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers={workers!r} is invalid: must be a positive integer")
    if not (isinstance(gpus_per_run, int | float) and gpus_per_run >= 0):
        raise ConfigError(f"gpus_per_run={gpus_per_run!r} is invalid: must be a non-negative number")
    if backend == "local" and (address is not None or gpus_per_run):
        raise ConfigError("--address and --gpus-per-run are for --backend ray or slurm")
    if backend != "local" and workers is not None:
        raise ConfigError(f"--workers is for --backend local ({backend} places runs by their --cpus-per-run)")
    if backend != "ray" and address is not None:
        raise ConfigError("--address is for --backend ray")
    if backend != "slurm" and slurm is not None:
        raise ConfigError("the --slurm-* options and --wait are for --backend slurm")
    if backend == "ray":
        check_ray_installed()
    if backend == "slurm":
        check_slurm(slurm or SlurmOptions(), gpus_per_run)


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
    slurm: SlurmOptions | None = None,
    report: Callable[[str], None] | None = None,
) -> SweepResult:
    """Train every run of the plan not yet done: finished runs are skipped, unfinished ones resumed."""
    say = report or (lambda line: print(f"[dpsac sweep] {line}", file=sys.stderr, flush=True))
    check_backend(backend, workers, address, gpus_per_run, slurm)
    ray = ray_connect(address) if backend == "ray" else None  # a cluster out of reach: nothing written yet
    runner: Runner
    if ray is not None:
        runner = RayRunner(ray, p.cpus_per_run, gpus_per_run)
    elif backend == "slurm":
        runner = SlurmRunner(slurm or SlurmOptions(), p.out, p.cpus_per_run, gpus_per_run)
    else:
        runner = LocalRunner(workers, p.cpus_per_run)
    try:
        return _sweep(p, runner, backend, say)
    finally:
        if ray is not None:
            ray.shutdown()


def _sweep(p: Plan, runner: Runner, backend: str, say: Callable[[str], None]) -> SweepResult:
    sweep_id = f"{time.strftime('%Y%m%d-%H%M%S')}-{uuid.uuid4().hex[:6]}"
    update_manifest(p)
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
    outcomes += runner.train(units, sweep_id, say)
    result = SweepResult(p.out, tuple(outcomes))
    log_event(p.records, "sweep-end", sweep=sweep_id, **{r: result.count(r) for r in get_args(Result)})
    return result


__all__ = [
    "BACKENDS",
    "ERROR_FILE",
    "GRID_KEYS",
    "PRESETS",
    "SWEEP_DIR",
    "Backend",
    "Outcome",
    "Plan",
    "Result",
    "RunState",
    "RunStatus",
    "Runner",
    "SlurmOptions",
    "SweepResult",
    "Variant",
    "check_backend",
    "check_key",
    "describe",
    "format_status",
    "log_event",
    "parse_assignment",
    "parse_overrides",
    "parse_value",
    "parse_variant",
    "plan",
    "populations",
    "read_events",
    "run",
    "run_name",
    "run_status",
    "run_unit",
    "statuses",
]
