"""The Slurm backend, through submitit: each unit (a run, or a population) is one task of a Slurm job array.

A job trains its unit exactly as a local worker does (``unit.run_unit``: the same locks, records, resumes).
Pre-emption and time limits: Slurm sends the job SIGUSR2 shortly before (submitit's ``--signal``; ``scancel
--signal=USR2`` does the same by hand); the run checkpoints at the end of its current step and stops, and the job
requeues itself, so that the requeued job resumes from that checkpoint. A job stopped by SIGTERM (``scancel``, a
node going down) is not requeued: running the same sweep command again resumes its runs. Each run's last job id
is kept in ``<out>/_sweep/slurm.json``, so that a rerun does not submit a run whose job is still queued or running,
and ``dpsac sweep --status`` shows the job's state. submitit's own files and the jobs' output go to
``<out>/_sweep/logs/slurm/``; each run's log is ``<out>/_sweep/logs/<run>.log``, as with the local backend.
"""

from __future__ import annotations

import importlib.util
import os
import re
import shutil
import subprocess
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from dpsac import runs
from dpsac.config import Config, ConfigError
from dpsac.sweep.records import SWEEP_DIR, log_event, read_events, run_name, run_status
from dpsac.sweep.unit import Outcome, Result, describe_outcome, run_unit

JOBS_FILE = "slurm.json"
# squeue's states of a job that will still run (or is running): a rerun must not submit its runs again
LIVE_STATES = frozenset(
    {"PENDING", "RUNNING", "REQUEUED", "REQUEUE_HOLD", "REQUEUE_FED", "RESIZING", "SUSPENDED", "CONFIGURING",
     "COMPLETING", "SIGNALING", "STAGE_OUT", "RESV_DEL_HOLD"}
)  # fmt: skip
POLL_S = 2.0  # how often --wait asks squeue
# Slurm's --time formats: minutes, minutes:seconds, hours:minutes:seconds, days-hours[:minutes[:seconds]]
_TIME = re.compile(r"(?:(?P<d>\d+)-)?(?P<a>\d+)(?::(?P<b>\d+))?(?::(?P<c>\d+))?")
_MEM = re.compile(r"\d+[KMGT]?", re.IGNORECASE)


@dataclass(frozen=True)
class SlurmOptions:
    """What each job asks Slurm for (besides --cpus-per-run and --gpus-per-run), and whether to wait for them."""

    partition: str | None = None
    time: str = "1-00:00:00"  # a job's time limit, in any of Slurm's --time formats
    mem: str | None = None  # memory per job, e.g. 8G; None: the partition's default
    array_parallelism: int | None = None  # at most this many of the array's jobs at once; None: no limit
    options: Mapping[str, str] = field(default_factory=dict)  # any other sbatch option, KEY=VALUE
    wait: bool = False  # wait for the jobs to end and report each run's outcome
    signal_delay_s: int = 90  # SIGUSR2 this many seconds before the time limit: time to finish a step


def time_minutes(text: str) -> int:
    """A Slurm --time value as whole minutes (rounded up); ConfigError where it does not parse."""
    m = _TIME.fullmatch(text.strip()) if isinstance(text, str) else None
    if m is None:
        raise ConfigError(
            f"slurm_time={text!r} is invalid: must be one of Slurm's --time formats, e.g. 90 (minutes), 2:00:00, 1-12"
        )
    d, a, b, c = (int(m[k]) if m[k] is not None else None for k in ("d", "a", "b", "c"))
    if d is not None:  # days-hours[:minutes[:seconds]]
        seconds = ((d * 24 + (a or 0)) * 60 + (b or 0)) * 60 + (c or 0)
    elif c is not None:  # hours:minutes:seconds
        seconds = ((a or 0) * 60 + (b or 0)) * 60 + c
    elif b is not None:  # minutes:seconds
        seconds = (a or 0) * 60 + b
    else:
        seconds = (a or 0) * 60
    if seconds <= 0:
        raise ConfigError(f"slurm_time={text!r} is invalid: must be longer than 0")
    return -(-seconds // 60)


def parse_option(item: str) -> tuple[str, str]:
    """``--slurm-option KEY=VALUE`` (an sbatch option without its dashes, e.g. qos=high or account=rl)."""
    key, sep, value = item.partition("=")
    key = key.strip().lstrip("-")
    if not sep or not re.fullmatch(r"[a-z][a-z0-9_-]*", key):
        raise ConfigError(f"--slurm-option {item!r} is invalid: must be KEY=VALUE with an sbatch option, e.g. qos=high")
    return key.replace("-", "_"), value


def _run(cmd: list[str]) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, timeout=60, check=False)


def check_slurm(opts: SlurmOptions, gpus_per_run: float) -> None:
    """ConfigError, before anything is submitted or written, for what would keep the jobs from running."""
    time_minutes(opts.time)  # the options themselves first: they are wrong anywhere
    if opts.mem is not None and _MEM.fullmatch(opts.mem) is None:
        raise ConfigError(f"slurm_mem={opts.mem!r} is invalid: must be a size such as 8G, 16000M or 4096")
    if opts.array_parallelism is not None and (
        not isinstance(opts.array_parallelism, int) or opts.array_parallelism < 1
    ):
        raise ConfigError(f"slurm_array_parallelism={opts.array_parallelism!r} is invalid: must be a positive integer")
    if gpus_per_run != int(gpus_per_run):
        raise ConfigError(f"gpus_per_run={gpus_per_run!r} is invalid for Slurm: must be a whole number of GPUs")
    if importlib.util.find_spec("submitit") is None:
        raise ConfigError("backend='slurm' needs submitit, which is not installed: pip install 'dpsac[slurm]'")
    missing = [c for c in ("sbatch", "squeue", "scontrol") if shutil.which(c) is None]
    if missing:
        raise ConfigError(f"backend='slurm' needs Slurm's commands on the PATH; {', '.join(missing)} not found there")
    if opts.partition is not None:
        got = _run(["sinfo", "-h", "-p", opts.partition, "-o", "%P"])
        if got.returncode != 0:
            raise ConfigError(f"cannot reach Slurm to check slurm_partition={opts.partition!r}: {got.stderr.strip()}")
        if not got.stdout.strip():
            known = _run(["sinfo", "-h", "-o", "%P"]).stdout.split()
            raise ConfigError(
                f"slurm_partition={opts.partition!r} is invalid: no such partition; "
                f"this cluster has {', '.join(p.rstrip('*') for p in known) or 'none'}"
            )


class SlurmJob:
    """What each job runs: its unit, then a requeue of itself if SIGUSR2 stopped it (pre-emption, time limit).

    ``checkpoint`` is submitit's hook for a SIGUSR2 that arrives outside training (while the job starts): the
    same unit is requeued as it is, and resumes from its runs' checkpoints.
    """

    def __call__(self, cfg_dicts: list[dict[str, Any]], sweep_id: str) -> list[dict[str, Any]]:
        outcomes = run_unit(cfg_dicts, sweep_id)  # threads from --cpus-per-run; Slurm places the job
        if any(o["result"] == "interrupted" and o["signal"] == "SIGUSR2" for o in outcomes):
            job = os.environ["SLURM_JOB_ID"]
            log_event(Path(cfg_dicts[0]["out"]) / SWEEP_DIR, "requeue", sweep=sweep_id, job=job)
            subprocess.run(["scontrol", "requeue", job], check=True, timeout=60)
        return outcomes

    def checkpoint(self, *args: Any, **kwargs: Any) -> Any:
        from submitit.helpers import DelayedSubmission

        return DelayedSubmission(self, *args, **kwargs)


def _jobs_path(out: Path) -> Path:
    return out / SWEEP_DIR / JOBS_FILE


def read_jobs(out: Path) -> dict[str, str]:
    """Each run's last Slurm job id (as squeue names it, e.g. 1234_5 for an array's task)."""
    try:
        jobs = runs.read_json(_jobs_path(out))
    except (OSError, ValueError):
        return {}
    return {str(k): str(v) for k, v in jobs.items()} if isinstance(jobs, dict) else {}


def job_states(job_ids: Sequence[str]) -> dict[str, str]:
    """squeue's state of each job still known to it (a job that ended is left out). Empty where squeue fails."""
    if not job_ids:
        return {}
    try:
        got = _run(["squeue", "-h", "-a", "-r", "-o", "%i %T", "-j", ",".join(sorted(set(job_ids)))])
    except (OSError, subprocess.TimeoutExpired):  # no squeue here (--status on another machine), or no answer
        return {}
    if got.returncode != 0:  # e.g. every job id has left squeue's memory ("Invalid job id specified")
        return {}
    states = {}
    for line in got.stdout.splitlines():
        parts = line.split()
        if len(parts) == 2:
            states[parts[0]] = parts[1]
    return states


def run_job_states(out: Path) -> dict[str, str]:
    """For ``--status``: each run's Slurm job and its state (ENDED once squeue no longer lists it)."""
    jobs = read_jobs(out)
    states = job_states(list(jobs.values()))
    return {name: f"{states.get(job, 'ENDED')} (job {job})" for name, job in jobs.items()}


class SlurmRunner:
    """Submits the units as one job array; with ``wait``, follows them until every job has left the queue."""

    def __init__(self, opts: SlurmOptions, out: Path, cpus_per_run: int, gpus_per_run: float) -> None:
        self.opts, self.out, self.cpus, self.gpus = opts, out, cpus_per_run, int(gpus_per_run)

    def _executor(self) -> Any:
        import submitit

        ex = submitit.SlurmExecutor(folder=str(self.out / SWEEP_DIR / "logs" / "slurm" / "%j"))
        params: dict[str, Any] = {
            "job_name": "dpsac-sweep",
            "time": time_minutes(self.opts.time),
            "cpus_per_task": self.cpus,
            "signal_delay_s": self.opts.signal_delay_s,
            "additional_parameters": {"requeue": True, **dict(self.opts.options)},
        }
        if self.opts.partition is not None:
            params["partition"] = self.opts.partition
        if self.opts.mem is not None:
            params["mem"] = self.opts.mem
        if self.gpus:
            params["gpus_per_node"] = self.gpus
        if self.opts.array_parallelism is not None:
            params["array_parallelism"] = self.opts.array_parallelism
        ex.update_parameters(**params)
        return ex

    def train(self, units: Sequence[list[Config]], sweep_id: str, report: Callable[[str], None]) -> list[Outcome]:
        jobs = read_jobs(self.out)
        live = job_states(list(jobs.values()))
        outcomes: list[Outcome] = []
        todo: list[list[Config]] = []
        for unit in units:
            queued = [
                (run_name(c), jobs[run_name(c)]) for c in unit if live.get(jobs.get(run_name(c), "")) in LIVE_STATES
            ]
            if queued:  # its job is still queued or running: never two jobs for one run
                for c in unit:
                    job = jobs.get(run_name(c), "?")
                    outcomes.append(Outcome(run_name(c), "busy", error=f"Slurm job {job} is {live.get(job, 'queued')}"))
                continue
            todo.append(unit)
        if not todo:
            return outcomes
        ex = self._executor()
        with ex.batch():
            submitted = [(unit, ex.submit(SlurmJob(), [c.to_dict() for c in unit], sweep_id)) for unit in todo]
        for unit, job in submitted:
            for c in unit:
                jobs[run_name(c)] = str(job.job_id)
                log_event(self.out / SWEEP_DIR, "submitted", sweep=sweep_id, run=run_name(c), job=str(job.job_id))
        runs.atomic_write_json(_jobs_path(self.out), jobs)
        ids = [str(job.job_id) for _, job in submitted]
        report(f"slurm: {len(ids)} jobs submitted ({ids[0].split('_')[0]}); follow them with dpsac sweep --status")
        if not self.opts.wait:
            return outcomes + [
                Outcome(run_name(c), "submitted", error=f"Slurm job {job.job_id}")
                for unit, job in submitted
                for c in unit
            ]
        while True:
            states = job_states(ids)
            if not any(states.get(i) in LIVE_STATES for i in ids):
                break
            time.sleep(POLL_S)
        # each run's end, from the files its jobs wrote: its status, and this sweep's events (how it started,
        # how long its last attempt trained)
        events = [e for e in read_events(self.out) if e.get("sweep") == sweep_id]
        starts = {e["run"]: e for e in events if e.get("event") == "start"}
        ends = {e["run"]: e for e in events if e.get("event") == "done"}
        for unit, job in submitted:
            for c in unit:
                st = run_status(self.out, run_name(c), c.total_steps)
                result: Result = "done" if st.state == "done" else "failed" if st.state == "failed" else "interrupted"
                mode = starts.get(st.name, {}).get("mode")
                seconds = float(ends.get(st.name, {}).get("seconds") or 0.0)
                o = Outcome(st.name, result, mode, st.step, st.last_eval, st.error, seconds)
                outcomes.append(o)
                report(describe_outcome(o) + f" (Slurm job {job.job_id})")
        return outcomes
