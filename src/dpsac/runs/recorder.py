"""The Recorder: everything a training loop writes into one run directory, in one place."""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpsac.config import Config
from dpsac.runs.checkpoints import save_checkpoint
from dpsac.runs.files import CSVLog, atomic_write_json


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
    goes. Opened once a resume has cut the logs back to the checkpoint's step (``truncate_logs``).
    """

    def __init__(
        self,
        cfg: Config,
        run_dir: Path,
        eval_columns: Sequence[str],
        progress_columns: Sequence[str],
        *,
        first_update: int,
        population: list[int] | None,
        purge_step: int | None,
    ) -> None:
        from dpsac.trackers import Trackers

        self.cfg, self.run_dir = cfg, run_dir
        self.first_update, self.population = first_update, population  # the step whose count first updates
        self.eval_log = CSVLog(run_dir / "eval.csv", eval_columns)
        self.progress_log = CSVLog(run_dir / "progress.csv", progress_columns)
        self.trackers = Trackers(cfg, run_dir, purge_step=purge_step)  # TensorBoard, and W&B

    def status(self, state: str, clock: Clock, last_eval: float | None, error: str | None = None) -> None:
        """status.json: running / done / stopped / interrupted / failed / diverged, and how far and how fast."""
        atomic_write_json(
            self.run_dir / "status.json",
            {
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
            },
        )

    def progress(self, row: dict[str, Any]) -> None:
        """One progress.csv row; its finite numbers also go to the trackers as train/<column>."""
        self.progress_log.append(row)
        for k, v in row.items():
            if k != "step" and isinstance(v, int | float) and math.isfinite(v):
                self.trackers.add_scalar(f"train/{k}", v, row["step"])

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

    def divergence(self, step: int, non_finite: list[str], metrics: dict[str, float]) -> str:
        """divergence.json, for a run stopped because ``non_finite`` became so; returns the message to raise."""
        atomic_write_json(
            self.run_dir / "divergence.json",
            {"step": step, "non_finite": non_finite, "metrics": {k: repr(v) for k, v in metrics.items()}},
        )
        return (
            f"run diverged at step {step}: {', '.join(non_finite)} became non-finite; diagnostics in "
            f"{self.run_dir / 'divergence.json'}, last good checkpoint kept"
        )

    def policy(self, spaces: Any, params: Any, step: int) -> None:
        """The final deterministic policy (policy.safetensors + policy.json), which ``load_policy`` reads."""
        from dpsac.policy import save_agent_policy

        save_agent_policy(self.run_dir, self.cfg, spaces, params, step)

    def close(self) -> None:
        self.eval_log.close()
        self.progress_log.close()
        self.trackers.close()
