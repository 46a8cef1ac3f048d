"""Where the trainer's scalars go: TensorBoard always, Weights & Biases as well with ``--wandb``.

W&B is optional (``pip install 'dpsac[wandb]'``) and never needed: ``WANDB_MODE=offline`` keeps its run
under ``<run_dir>/wandb/`` without a network, for a later ``wandb sync``.
"""

from __future__ import annotations

import secrets
import sys
from pathlib import Path
from typing import Any

from dpsac.config import Config

WANDB_ID_FILE = "wandb_id"  # in <run_dir>/wandb/: a resumed run continues the same W&B run
# What tensorboardX imports when it can, for what a run never gives it (torch tensors, s3:// and gs:// paths):
# refused, since importing them (torch above all) slows every run's start by seconds
_TENSORBOARDX_OPTIONAL = ("torch", "boto3", "google.cloud.storage")


class Trackers:
    """The ``add_scalar`` / ``flush`` / ``close`` of tensorboardX's SummaryWriter, sent to each tracker."""

    def __init__(self, cfg: Config, run_dir: Path, purge_step: int | None) -> None:
        self.tb = _summary_writer_class()(str(run_dir), purge_step=purge_step, flush_secs=30)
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
        self.tb.close()
        if self.wandb is not None:
            self.wandb.finish()


def _summary_writer_class() -> Any:
    """tensorboardX's SummaryWriter, imported with its optional imports refused (those already made stay)."""
    refused = [] if "tensorboardX" in sys.modules else [m for m in _TENSORBOARDX_OPTIONAL if m not in sys.modules]
    for m in refused:
        sys.modules[m] = None  # type: ignore[assignment]  # `import m` raises ImportError, which tensorboardX expects
    try:
        from tensorboardX import SummaryWriter
    finally:
        for m in refused:
            del sys.modules[m]
    return SummaryWriter


def _wandb_run(cfg: Config, run_dir: Path) -> Any:
    import wandb

    directory = run_dir / "wandb"
    directory.mkdir(exist_ok=True)
    id_file = directory / WANDB_ID_FILE
    if not id_file.exists():
        id_file.write_text(secrets.token_hex(8))
    return wandb.init(
        project=cfg.wandb_project,
        id=id_file.read_text().strip(),
        resume="allow",
        name="/".join(run_dir.parts[-3:]),  # <env>/<algo>/seed_<k>: the seeds of one curve share a group
        group="/".join(run_dir.parts[-3:-1]),
        config=cfg.to_dict(),
        dir=str(run_dir),
    )
