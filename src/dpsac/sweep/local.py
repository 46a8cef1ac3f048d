"""The local backend: each unit in a worker process of its own, pinned to its cores."""

from __future__ import annotations

import contextlib
import multiprocessing
import multiprocessing.connection
import os
import signal
from collections import deque
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dpsac.config import Config
from dpsac.device import usable_cores
from dpsac.sweep.records import SWEEP_DIR, run_log_path, run_name
from dpsac.sweep.unit import Outcome, describe_outcome, record_unit_crash, run_unit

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
    cores = usable_cores()
    n = workers if workers is not None else max(1, len(cores) // cpus_per_run)
    return [[cores[(i * cpus_per_run + j) % len(cores)] for j in range(cpus_per_run)] for i in range(n)]


def _describe_start(unit: Sequence[Config]) -> str:
    if len(unit) == 1:
        return f"start {run_name(unit[0])}"
    log = run_log_path(Path(SWEEP_DIR), run_name(unit[0])).as_posix()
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
            got = record_unit_crash(unit, sweep_id, f"its worker process ended with {why} before reporting")
        conn.close()
        for outcome in got:
            outcomes.append(outcome)
            report(describe_outcome(outcome))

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


class LocalRunner:
    """Each unit in a worker process of its own, one per slot of cores (``core_slots``)."""

    def __init__(self, workers: int | None, cpus_per_run: int) -> None:
        self.slots = core_slots(workers, cpus_per_run)

    def train(self, units: Sequence[list[Config]], sweep_id: str, report: Callable[[str], None]) -> list[Outcome]:
        return _run_local(units, sweep_id, self.slots, report)
