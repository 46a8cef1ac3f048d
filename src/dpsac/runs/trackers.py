"""Where the trainer's scalars go: TensorBoard always, Weights & Biases as well with ``--wandb``.

W&B is optional (``pip install 'dpsac[wandb]'``) and never needed: ``WANDB_MODE=offline`` keeps its run
under ``<run_dir>/wandb/`` without a network, for a later ``wandb sync``.
"""

from __future__ import annotations

import contextlib
import secrets
import socket
import sys
import time
import types
from pathlib import Path
from typing import Any

from dpsac.config import Config
from dpsac.runs.files import atomic_write_bytes, write_error

WANDB_ID_FILE = "wandb_id"  # in <run_dir>/wandb/: a resumed run continues the same W&B run
# What tensorboardX imports when it can, for what a run never gives it (torch tensors, s3:// and gs:// paths):
# refused, since importing them (torch above all) slows every run's start by seconds
_TENSORBOARDX_OPTIONAL = ("torch", "boto3", "google.cloud.storage")


class Trackers:
    """The ``add_scalar`` / ``flush`` / ``close`` of tensorboardX's SummaryWriter, sent to each tracker.

    A write of TensorBoard's file that fails (a full disk) raises WriteError, naming it and the free space.
    """

    def __init__(self, cfg: Config, run_dir: Path, purge_step: int | None) -> None:
        self.tb = EventFile(run_dir, purge_step)
        self.wandb = _wandb_run(cfg, run_dir) if cfg.wandb else None

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self.tb.add_scalar(tag, value, step)
        if self.wandb is not None:
            # W&B merges the calls of one step into one row; a step lower than one logged before (a resumed
            # run that had logged past its checkpoint) is dropped by W&B with a warning
            self.wandb.log({tag: value}, step=step)

    def flush(self) -> None:
        self.tb.flush()

    def close(self) -> None:
        try:
            self.tb.close()
        finally:
            if self.wandb is not None:
                self.wandb.finish()


class EventFile:
    """TensorBoard's event file, as tensorboardX's SummaryWriter writes it, but from the caller's thread.

    SummaryWriter writes from a thread of its own: there a full disk is a traceback on stderr, and a writer whose
    queue then fills blocks the run. Here a failed write raises WriteError where the run can stop cleanly.
    """

    def __init__(self, run_dir: Path, purge_step: int | None) -> None:
        tbx = _tensorboardx()
        self._event, self._session_log, self._scalar = tbx.Event, tbx.SessionLog, tbx.scalar
        self.path = run_dir / f"events.out.tfevents.{int(time.time())}.{socket.gethostname()}"
        try:
            self._file = tbx.RecordWriter(str(self.path))
        except OSError as e:
            raise write_error(self.path, e) from e
        self._write(tbx.Event(file_version="brain.Event:2"))
        if purge_step is not None:  # TensorBoard hides what an earlier file logged past the resumed checkpoint
            self._write(tbx.Event(step=purge_step, file_version="brain.Event:2"))
            self._write(tbx.Event(step=purge_step, session_log=tbx.SessionLog(status=tbx.SessionLog.START)))

    def _write(self, event: Any) -> None:
        event.wall_time = time.time()
        try:
            self._file.write(event.SerializeToString())  # buffered: a full disk shows here or at the flush
        except OSError as e:
            raise write_error(self.path, e) from e

    def add_scalar(self, tag: str, value: float, step: int) -> None:
        self._write(self._event(step=int(step), summary=self._scalar(tag, value)))

    def flush(self) -> None:
        try:
            self._file.flush()  # and fsync
        except OSError as e:
            raise write_error(self.path, e) from e

    def close(self) -> None:
        try:
            self.flush()
        finally:
            with contextlib.suppress(OSError):
                self._file.close()  # closed even where its last flush failed, so nothing is left to flush at exit


def _tensorboardx() -> Any:
    """What the event file needs of tensorboardX, imported with its optional imports refused (those already
    made stay)."""
    refused = [] if "tensorboardX" in sys.modules else [m for m in _TENSORBOARDX_OPTIONAL if m not in sys.modules]
    for m in refused:
        sys.modules[m] = None  # type: ignore[assignment]  # `import m` raises ImportError, which tensorboardX expects
    try:
        from tensorboardX import RecordWriter
        from tensorboardX.proto.event_pb2 import Event, SessionLog
        from tensorboardX.summary import scalar
    finally:
        for m in refused:
            del sys.modules[m]
    return types.SimpleNamespace(RecordWriter=RecordWriter, Event=Event, SessionLog=SessionLog, scalar=scalar)


def _wandb_run(cfg: Config, run_dir: Path) -> Any:
    import wandb

    directory = run_dir / "wandb"
    try:
        directory.mkdir(exist_ok=True)
    except OSError as e:
        raise write_error(directory, e) from e
    id_file = directory / WANDB_ID_FILE
    if not id_file.exists():
        atomic_write_bytes(id_file, secrets.token_hex(8).encode())  # whole: a torn id would start another W&B run
    return wandb.init(
        project=cfg.wandb_project,
        id=id_file.read_text().strip(),
        resume="allow",
        name="/".join(run_dir.parts[-3:]),  # <env>/<algo>/seed_<k>: the seeds of one curve share a group
        group="/".join(run_dir.parts[-3:-1]),
        config=cfg.to_dict(),
        dir=str(run_dir),
    )
