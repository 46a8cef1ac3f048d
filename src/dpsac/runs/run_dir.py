"""The run directory: where a run lives, and opening it to start, resume or overwrite."""

from __future__ import annotations

import os
import shutil
from pathlib import Path
from typing import Any

from dpsac.config import Config, ConfigError
from dpsac.runs.files import check_output_dir, read_json

# Keys allowed to differ between a run's config.json and the command that resumes it: they do not change
# what is computed (device, threads, buffer_device and env_processes change speed, total_steps only where
# the run stops, out is where the directory was found, wandb only where the scalars are also sent).
RESUMABLE_CHANGES = frozenset(
    {"total_steps", "device", "threads", "out", "wandb", "wandb_project", "buffer_device", "env_processes"}
)


def run_dir_for(out: str | os.PathLike[str], cfg: Config) -> Path:
    safe_env = cfg.env.replace("/", "_").replace(":", "_")
    # a label (a sweep's variant) stands in for the algo, so that variants of one algo get their own curves
    return Path(out) / safe_env / cfg.run_label / f"seed_{cfg.seed}"


def check_writable(out: Path) -> None:
    """Fail early, before anything is written, if ``out`` cannot hold run directories."""
    check_output_dir(out, "out")


def config_differences(saved: dict[str, Any], current: dict[str, Any]) -> list[str]:
    # a key that an older dpsac did not write yet had its default then
    defaults = Config().to_dict()
    keys = sorted((set(saved) | set(current)) - RESUMABLE_CHANGES)
    return [k for k in keys if saved.get(k, defaults.get(k)) != current.get(k, defaults.get(k))]


def prepare_run_dir(run_dir: Path, cfg: Config, resume: bool, overwrite: bool) -> bool:
    """Check the run directory may be used; returns True if it holds a run to resume.

    Raises ConfigError (before anything is written) when it holds a run and neither flag was given,
    or when resuming a run whose configuration differs. ``resume`` on an empty directory starts afresh.
    """
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite conflict: give one (resume continues, overwrite restarts)")
    check_writable(run_dir.parent)
    if not run_dir.exists() or not any(run_dir.iterdir()):
        return False
    if overwrite:
        return False
    if not resume:
        raise ConfigError(
            f"run directory {str(run_dir)!r} already holds a run: pass --resume to continue it "
            "or --overwrite to start it again"
        )
    cfg_path = run_dir / "config.json"
    if not cfg_path.exists():
        raise ConfigError(f"cannot resume {str(run_dir)!r}: it has no config.json")
    try:
        saved = read_json(cfg_path)["config"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"cannot resume {str(run_dir)!r}: its config.json is unreadable ({e})") from e
    diff = config_differences(saved, cfg.to_dict())
    if diff:
        raise ConfigError(f"cannot resume {str(run_dir)!r}: its config.json differs from this command in {diff}")
    return True


def clear_run_dir(run_dir: Path) -> None:
    if run_dir.exists():
        shutil.rmtree(run_dir)
