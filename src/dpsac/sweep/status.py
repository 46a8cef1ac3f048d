"""What a sweep's files say of its runs: each run's status, and what a sweep would do with each (--dry-run)."""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

from dpsac import runs
from dpsac.sweep.grid import Plan, populations
from dpsac.sweep.records import RunStatus, run_name, run_status, run_statuses
from dpsac.sweep.slurm import run_job_states


def statuses(out: str | os.PathLike[str]) -> list[RunStatus]:
    """Every run a sweep planned into ``out`` or found there, with its Slurm job's state where it has one."""
    jobs = run_job_states(Path(out))
    return [dataclasses.replace(r, slurm=jobs[r.name]) if r.name in jobs else r for r in run_statuses(out)]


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
