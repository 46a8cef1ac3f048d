"""The run directory: configuration, metrics, evaluations and checkpoints, all written atomically.

Every trainer (dpsac's, ``dpsac.train``, and a peer's, ``dpsac.peers``) writes through one ``Recorder`` per run
directory (``recorder.py``; TensorBoard and W&B through ``trackers.py``), and shares what lies beside it: the
metric window (``window.py``), progress.csv's row (``progress.py``), the divergence check (``divergence.py``), the
stop signals (``signals.py``) and the training episodes' seeds (``seeds.py``).

<out>/<env>/<algo>/seed_<k>/
  config.json                 resolved configuration, versions, hardware, git commit, command line
  eval.csv, progress.csv      one row per evaluation / per log interval, appended whole and fsynced
  events.out.tfevents.*       TensorBoard
  status.json                 running / done / failed, the step reached, compile time, speed
  checkpoint/                 state.safetensors (arrays) + meta.json (counters, RNG states, checksums)
  checkpoint.prev/            the checkpoint before it, kept as a fallback
  policy.safetensors, policy.json   the final policy (see policy.py)

Nothing is ever pickled: arrays go through safetensors, everything else through JSON.
"""

from dpsac.runs.checkpoints import (
    CHECKPOINT,
    CHECKPOINT_PREV,
    CHECKPOINT_TMP,
    CheckpointWriteError,
    checkpoint_steps,
    find_checkpoint,
    flatten_named,
    load_checkpoint,
    population_resume_step,
    resumable_steps,
    save_checkpoint,
    truncate_logs,
    unflatten_named,
)
from dpsac.runs.divergence import DivergenceError
from dpsac.runs.files import CSVLog, atomic_write_bytes, atomic_write_json, read_csv, read_json
from dpsac.runs.provenance import CPU_ISA, LOCK_FILE, git_commit, hardware, lock, provenance, versions
from dpsac.runs.recorder import Clock, Recorder
from dpsac.runs.run_dir import (
    RESUMABLE_CHANGES,
    check_writable,
    clear_run_dir,
    config_differences,
    prepare_run_dir,
    run_dir_for,
)
from dpsac.runs.seeds import episode_seed, eval_seed
from dpsac.runs.signals import Interrupted, deferred_signals

__all__ = [
    "CHECKPOINT",
    "CHECKPOINT_PREV",
    "CHECKPOINT_TMP",
    "CPU_ISA",
    "LOCK_FILE",
    "RESUMABLE_CHANGES",
    "CSVLog",
    "CheckpointWriteError",
    "Clock",
    "DivergenceError",
    "Interrupted",
    "Recorder",
    "atomic_write_bytes",
    "atomic_write_json",
    "check_writable",
    "checkpoint_steps",
    "clear_run_dir",
    "config_differences",
    "deferred_signals",
    "episode_seed",
    "eval_seed",
    "find_checkpoint",
    "flatten_named",
    "git_commit",
    "hardware",
    "load_checkpoint",
    "lock",
    "population_resume_step",
    "prepare_run_dir",
    "provenance",
    "read_csv",
    "read_json",
    "resumable_steps",
    "run_dir_for",
    "save_checkpoint",
    "truncate_logs",
    "unflatten_named",
    "versions",
]
