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

from dpsac.sweep.backend import BACKENDS, Backend, Runner, check_backend
from dpsac.sweep.driver import SweepResult, run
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
from dpsac.sweep.records import (
    ERROR_FILE,
    RunState,
    RunStatus,
    format_status,
    log_event,
    read_events,
    run_name,
    run_status,
)
from dpsac.sweep.slurm import SlurmOptions
from dpsac.sweep.status import describe, statuses
from dpsac.sweep.unit import Outcome, Result, run_unit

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
