"""A unit of a sweep, one run or a population, trained in a process started for it: the body of every backend's
worker (a local process, a Ray task, a Slurm job), and the records of how each of its runs ended."""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import os
import platform
import re
import signal
import sys
import time
import traceback
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from dpsac import runs
from dpsac.config import Config
from dpsac.device import pin_to_cores
from dpsac.sweep.records import (
    ERROR_FILE,
    SWEEP_DIR,
    log_event,
    now,
    read_events,
    read_status,
    run_lock,
    run_log_path,
    run_name,
    run_status,
)

# --- one run, in a process of its own


# submitted: handed to a scheduler (Slurm) that trains it later; the sweep returned without waiting
Result = Literal["done", "skipped", "failed", "interrupted", "busy", "submitted"]


@dataclass(frozen=True)
class Outcome:
    name: str
    result: Result
    mode: str | None = None  # fresh, restart (an unfinished run without a checkpoint) or resume
    step: int | None = None
    last_eval: float | None = None
    error: str | None = None
    seconds: float = 0.0
    signal: str | None = None  # interrupted: the signal that stopped it (SIGUSR2 asks a Slurm job to requeue)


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
    pin_to_cores(cores)
    # several runs share a GPU in a sweep: JAX's default of taking 75% of its memory per process would not fit
    os.environ.setdefault("XLA_PYTHON_CLIENT_PREALLOCATE", "false")


def _record_crash(cfg: Config, sweep_id: str, why: str, log: Path | None = None) -> Outcome:
    """A worker that died without reporting (a signal, the OOM killer, a lost Ray node): say so in its run.

    ``log``: the worker's log, where it is not the run's own (a population's).
    """
    name = run_name(cfg)
    run_dir = runs.run_dir_for(cfg.out, cfg)
    error = f"WorkerDied: {why}"
    log = log or run_log_path(Path(cfg.out) / SWEEP_DIR, name)
    _record_failure(
        run_dir,
        f"{error}\n\nrun {name}, sweep {sweep_id}, {now()}; its log: {log}\n",
        Path(cfg.out) / SWEEP_DIR,
        sweep=sweep_id,
        run=name,
        error=error,
    )
    return Outcome(name, "failed", error=error)


def _record_failure(run_dir: Path, text: str, records: Path, **event: Any) -> None:
    """A failed run's error.txt and its event; where even these cannot be written (the full disk that may have
    failed the run), the sweep's summary still names the failure, so it is not a second error here."""
    with contextlib.suppress(OSError):
        run_dir.mkdir(parents=True, exist_ok=True)
        runs.atomic_write_bytes(run_dir / ERROR_FILE, text.encode())
    with contextlib.suppress(OSError):
        log_event(records, "failed", **event)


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
    log_path = run_log_path(records, run_name(cfgs[0]))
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
            if not locks.enter_context(run_lock(records, name)):
                outcomes[name] = Outcome(name, "busy", error="another process is training it")
                continue
            status = read_status(runs.run_dir_for(cfg.out, cfg))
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

    A population resumes all its seeds at one checkpoint step (``runs.population_resume_step``), so members with a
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
        reached.append(int(read_status(run_dir).get("step") or 0))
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
        if run_log_path(records, name) != log_path:  # a member's own log points to the population's
            _append_log_line(
                run_log_path(records, name),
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
        status = read_status(run_dir)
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
    from dpsac.train import DivergenceError, Interrupted

    status = read_status(run_dir)
    state, step, last_eval = status.get("state"), status.get("step"), status.get("last_eval")
    if state == "done" and isinstance(e, DivergenceError):
        log_event(records, "done", sweep=sweep_id, run=name, step=step, seconds=round(seconds, 1))
        return Outcome(name, "done", mode, step, last_eval, None, seconds)
    if state != "diverged" and (isinstance(e, KeyboardInterrupt) or state == "interrupted"):
        by = signal.Signals(e.signum).name if isinstance(e, Interrupted) else None
        log_event(records, "interrupted", sweep=sweep_id, run=name, step=step, **({"signal": by} if by else {}))
        return Outcome(name, "interrupted", mode, step, last_eval, None, seconds, by)
    error = f"{type(e).__name__}: {e}"
    if state == "diverged":
        where = str(run_dir / "divergence.json")
        # DivergenceError joins its members' "run diverged at step ..." with "; " (found inside each, too)
        parts = re.split(r"; (?=run diverged at step )", str(e)) if isinstance(e, DivergenceError) else []
        mine = [part for part in parts if where in part]
        error = f"DivergenceError: {mine[0] if mine else f'run diverged at step {step}; diagnostics in {where}'}"
    where = f"in a population of seeds {seeds}, sweep {sweep_id}, {now()}; its log: {log_path}"
    if alone:  # a run alone: its log is its own, named after it
        where = f"sweep {sweep_id}, {now()}"
    text = f"{error}\n\nrun {name}, {where}\n\n{tb}"
    _record_failure(run_dir, text, records, sweep=sweep_id, run=name, step=step, error=error)
    return Outcome(name, "failed", mode, step, last_eval, error, seconds)


def _record_population_crash(cfgs: Sequence[Config], sweep_id: str, why: str) -> list[Outcome]:
    """A population's worker died without reporting: each member it had not finished is recorded as crashed.

    What it had finished (its end in this sweep's events), skipped (done) or left to another process stays so.
    """
    out = Path(cfgs[0].out)
    log = run_log_path(out / SWEEP_DIR, run_name(cfgs[0]))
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


def record_unit_crash(unit: Sequence[Config], sweep_id: str, why: str) -> list[Outcome]:
    return [_record_crash(unit[0], sweep_id, why)] if len(unit) == 1 else _record_population_crash(unit, sweep_id, why)


def describe_outcome(o: Outcome) -> str:
    ev = "" if o.last_eval is None else f", last eval {o.last_eval:.1f}"
    if o.result == "done":
        return f"done {o.name} ({o.mode}, step {o.step}{ev}, {o.seconds:.0f} s)"
    if o.result == "failed":
        return f"FAILED {o.name}: {o.error}"
    if o.result == "interrupted":
        return f"interrupted {o.name} at step {o.step}"
    return f"{o.result} {o.name}" + (f": {o.error}" if o.error else "")
