"""The Recorder: everything a training loop writes into one run directory, in one place."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import time
from collections.abc import Callable, Collection, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpsac.config import Config
from dpsac.runs.checkpoints import save_checkpoint
from dpsac.runs.divergence import non_finite
from dpsac.runs.files import CSVLog, WriteError, atomic_write_json, overwrite_in_place, write_error
from dpsac.runs.progress import WindowSummary, progress_columns, progress_row

# Written as a run ends on an error, and never raising: the error that ended the run is the one to report.
LAST_WORDS = frozenset({"failed", "interrupted"})


@dataclasses.dataclass
class Clock:
    """Where training stands, as status.json and the checkpoint record it."""

    step: int = 0  # environment steps taken (by every seed of a population)
    train_time: float = 0.0  # seconds spent training, without evaluations, checkpoints and the compile
    compile_s: float | None = None  # the first update's compile, reported apart from the speed


class Recorder:
    """Everything the training loop writes into one run directory, in one place.

    eval.csv and progress.csv (each row also sent to TensorBoard and W&B), status.json, the checkpoint,
    divergence.json and the final policy. The loop says what happened and when; the recorder says where it
    goes, and holds the divergence check: a progress row whose update metrics (but the ``sparse`` ones, NaN
    where they do not apply) became non-finite stops the run. Opened once a resume has cut the logs back to the
    checkpoint's step (``truncate_logs``).

    A write that fails (a full disk) raises ``WriteError``, one line naming the file and the free space, and
    leaves no temporary file or torn row: a resume once there is room goes on from the last checkpoint.
    Given ``clock`` (where the run stands), the recorder writes status.json before its logs, so that a failure
    to open them can still say ``failed`` there.
    """

    def __init__(
        self,
        cfg: Config,
        run_dir: Path,
        eval_columns: Sequence[str],
        metrics: Mapping[str, tuple[int, ...]],
        *,
        sparse: Collection[str],
        first_update: int,
        population: list[int] | None,
        purge_step: int | None,
        clock: Clock | None = None,
        last_eval: float | None = None,
    ) -> None:
        from dpsac.runs.trackers import Trackers

        self.cfg, self.run_dir, self.sparse = cfg, run_dir, frozenset(sparse)
        self.first_update, self.population = first_update, population  # the step whose count first updates
        try:
            if clock is not None:
                self.status("running", clock, last_eval)
            with contextlib.ExitStack() as opened:  # a log that cannot be opened closes those opened before it
                self.eval_log = opened.enter_context(contextlib.closing(CSVLog(run_dir / "eval.csv", eval_columns)))
                self.progress_log = opened.enter_context(
                    contextlib.closing(CSVLog(run_dir / "progress.csv", progress_columns(metrics)))
                )
                self.trackers = Trackers(cfg, run_dir, purge_step=purge_step)  # TensorBoard, and W&B
                opened.pop_all()
        except WriteError as e:
            if clock is not None:
                self.status("failed", clock, last_eval, error=f"{type(e).__name__}: {e}")
            raise

    def status(self, state: str, clock: Clock, last_eval: float | None, error: str | None = None) -> None:
        """status.json: running / done / stopped / interrupted / failed / diverged, and how far and how fast.

        A status of ``LAST_WORDS`` never raises: where a full disk has no room for a new file it is written over
        the old one in place, and where even that fails the old one stays.
        """
        record = {
            "state": state,
            "step": clock.step,
            "total_steps": self.cfg.total_steps,
            "last_eval": last_eval,
            "compile_s": clock.compile_s,
            "train_time_s": round(clock.train_time, 3),
            "sps": round(clock.step / clock.train_time, 2) if clock.train_time > 0 else None,
            "steps_with_updates": max(clock.step - self.first_update + 1, 0),
            "population": self.population,
            "error": error,
            "updated": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
        }
        path = self.run_dir / "status.json"
        if state not in LAST_WORDS:
            atomic_write_json(path, record)
            return
        try:
            atomic_write_json(path, record)
        except WriteError:
            with contextlib.suppress(OSError):
                overwrite_in_place(path, (json.dumps(record, indent=2) + "\n").encode())

    def progress(self, clock: Clock, window: WindowSummary, last_eval: float | None) -> str | None:
        """progress.csv's row of the window that ends at ``clock``, its finite numbers also sent to the trackers as
        train/<column>; where one of the window's metrics became non-finite the row is not written: the run diverged
        (``diverged``), and the message it stops with is returned."""
        bad = self.non_finite(window.metrics)
        if bad:
            return self.diverged(clock, bad, dict(window.metrics), last_eval)
        row = progress_row(clock.step, clock.train_time, window)
        self.progress_log.append(row)
        for k, v in row.items():
            if k != "step" and isinstance(v, int | float) and math.isfinite(v):
                self.trackers.add_scalar(f"train/{k}", v, row["step"])
        return None

    def non_finite(self, metrics: Mapping[str, float]) -> list[str]:
        """The update metrics that stop this run: non-finite ones, but for its sparse metrics."""
        return non_finite(metrics, self.sparse)

    def evaluation(self, row: dict[str, Any], return_std: float) -> None:
        """One eval.csv row; its mean and standard deviation also go to the trackers, flushed at once."""
        self.eval_log.append(row)
        self.trackers.add_scalar("eval/return_mean", row["return_mean"], row["step"])
        self.trackers.add_scalar("eval/return_std", return_std, row["step"])
        self.trackers.flush()

    def checkpoint(self, clock: Clock, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """The resumable checkpoint: the arrays, and the metadata with the clock's counters added."""
        clock_meta = {"step": clock.step, "train_time": clock.train_time, "compile_s": clock.compile_s}
        save_checkpoint(self.run_dir, arrays, {**clock_meta, **meta})

    def diverged(self, clock: Clock, bad: list[str], metrics: dict[str, float], last_eval: float | None) -> str:
        """divergence.json and status.json's ``diverged``, for a run stopped because ``bad`` became non-finite (its
        last good checkpoint stays); returns the message to raise."""
        atomic_write_json(
            self.run_dir / "divergence.json",
            {"step": clock.step, "non_finite": bad, "metrics": {k: repr(v) for k, v in metrics.items()}},
        )
        self.status("diverged", clock, last_eval)
        return (
            f"run diverged at step {clock.step}: {', '.join(bad)} became non-finite; diagnostics in "
            f"{self.run_dir / 'divergence.json'}, last good checkpoint kept"
        )

    def policy(self, write: Callable[[Path], None]) -> None:
        """The final deterministic policy (policy.safetensors + policy.json, which ``load_policy`` reads), as the
        trainer's ``write(run_dir)`` writes it (``policy.save_agent_policy``, which asks the agents what the
        algorithm's policy is); a write that fails is a ``WriteError``, as every other."""
        from safetensors import SafetensorError

        try:
            write(self.run_dir)
        except (OSError, SafetensorError) as e:  # safetensors reports a failed write as its own error
            if isinstance(e, WriteError):
                raise
            raise write_error(self.run_dir / "policy.safetensors", e) from e

    def flush(self) -> None:
        """What the trackers hold, onto the disk: before a run's last status, so that closing writes nothing."""
        self.trackers.flush()

    def close(self) -> None:
        """Closes the logs and trackers; never raises, as it also runs on the way down from an error."""
        self.eval_log.close()
        self.progress_log.close()
        with contextlib.suppress(OSError):
            self.trackers.close()
