"""A sweep: the runs of a plan not yet done, trained by a backend, and what came of each."""

from __future__ import annotations

import sys
import time
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import get_args

from dpsac.config import Config
from dpsac.sweep.backend import Backend, Runner, open_runner
from dpsac.sweep.grid import Plan, populations
from dpsac.sweep.records import ERROR_FILE, log_event, run_name, run_status, update_manifest
from dpsac.sweep.slurm import SlurmOptions
from dpsac.sweep.unit import Outcome, Result


@dataclass(frozen=True)
class SweepResult:
    """How each run of a sweep ended: counted, summed up in words, and as the command's exit code."""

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
    with open_runner(p, backend, workers, address, gpus_per_run, slurm) as runner:
        return _sweep(p, runner, backend, say)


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
