"""The run directory: configuration, metrics, evaluations and checkpoints, all written atomically.

The training loop writes through one ``Recorder`` per run directory, at the bottom of this file.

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

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import importlib.metadata
import json
import logging
import math
import os
import platform
import shutil
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from dpsac.config import Config, ConfigError

log = logging.getLogger("dpsac")

CHECKPOINT, CHECKPOINT_PREV, CHECKPOINT_TMP = "checkpoint", "checkpoint.prev", "checkpoint.tmp"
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


# --- atomic files


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, fsync, then rename over it: readers see old or new, never half."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    _fsync_dir(path.parent)


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


class CSVLog:
    """An append-only CSV whose every row is one write() followed by fsync, so a kill tears no row."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        if not path.exists() or path.stat().st_size == 0:
            atomic_write_bytes(path, (",".join(self.columns) + "\n").encode())
        else:
            header = path.open().readline().rstrip("\n").split(",")
            if header != self.columns:
                raise ValueError(f"{path} has columns {header}, expected {self.columns}")
        self._f = open(path, "a")  # noqa: SIM115 (kept open for the run's life)

    def append(self, row: dict[str, Any]) -> None:
        line = ",".join(_fmt(row.get(c, "")) for c in self.columns) + "\n"
        self._f.write(line)
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()

    @staticmethod
    def truncate_after(path: Path, step: int) -> None:
        """Keep the header and rows with step <= ``step``; drop a torn last line. Used when resuming."""
        if not path.exists():
            return
        text = path.read_text()
        lines = text.split("\n")
        complete = lines[:-1]  # the part after the last newline is empty or a torn row
        if not complete:
            return
        kept = [complete[0]] + [ln for ln in complete[1:] if ln and int(float(ln.split(",", 1)[0])) <= step]
        atomic_write_bytes(path, ("\n".join(kept) + "\n").encode())


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return repr(float(v))
    if isinstance(v, list | tuple | np.ndarray):
        return " ".join(_fmt(x) for x in v)  # one CSV cell of space-separated values
    return str(v)


def read_csv(path: Path) -> list[dict[str, str]]:
    lines = [ln for ln in path.read_text().split("\n") if ln]
    header = lines[0].split(",")
    return [dict(zip(header, ln.split(","), strict=True)) for ln in lines[1:]]


# --- provenance


def versions(cfg: Config | None = None) -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    pkgs = ["dpsac", "jax", "jaxlib", "optax", "numpy", "gymnasium", "mujoco", "safetensors", "tensorboardX"]
    if cfg is not None and cfg.impl == "sb3":
        pkgs += ["stable-baselines3", "torch"]
    for pkg in pkgs:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


LOCK_FILE = "dpsac-lock.txt"  # scripts/setup.sh copies the lock it installed into the environment's prefix


def lock() -> dict[str, Any] | None:
    """The lock this environment was installed from (its sha256), and every package that differs from it now.

    None where no lock installed the environment (``pip install dpsac`` keeps pyproject.toml's ranges).
    """
    path = Path(sys.prefix) / LOCK_FILE
    try:
        text = path.read_text()
    except OSError:
        return None
    pins = {}
    for line in text.splitlines():
        if line[:1].isalnum() and "==" in line:
            name, version = line.split(" ", 1)[0].split("==", 1)
            pins[_canonical(name)] = version
    installed = {_canonical(d.metadata["Name"]): d.version for d in importlib.metadata.distributions()}
    return {
        "sha256": hashlib.sha256(text.encode()).hexdigest(),
        "header": next((ln for ln in text.splitlines() if ln.startswith("#")), ""),
        "differences": {name: installed.get(name) for name, v in sorted(pins.items()) if installed.get(name) != v},
    }


def _canonical(name: str) -> str:
    return "-".join(name.lower().replace("_", "-").replace(".", "-").split("-"))


# the instruction sets XLA's CPU compiler targets when the host has them: the same seed gives the same digits
# only on CPUs with the same ones (numerics of the compiled matmuls differ between AVX2 and AVX-512)
CPU_ISA = (
    "avx",
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_bf16",
)


def hardware() -> dict[str, Any]:
    import jax

    cpu_model = platform.processor() or None
    flags: set[str] = set()
    with contextlib.suppress(OSError):
        first_cpu = Path("/proc/cpuinfo").read_text().split("\n\n", 1)[0]
        fields = dict(ln.split(":", 1) for ln in first_cpu.splitlines() if ":" in ln)
        fields = {k.strip(): v.strip() for k, v in fields.items()}
        cpu_model = fields.get("model name", cpu_model)
        flags = set(fields.get("flags", "").split())
    mem = None
    with contextlib.suppress(OSError, ValueError, IndexError):
        mem = int(Path("/proc/meminfo").read_text().split("\n")[0].split()[1]) * 1024
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "machine": platform.machine(),
        "system": platform.platform(),
        "cpu": cpu_model,
        "cpu_count": os.cpu_count(),
        "cpus_usable": affinity,
        "memory_bytes": mem,
        "cpu_isa": [f for f in CPU_ISA if f in flags],
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "accelerators": sorted({d.device_kind for d in jax.devices() if d.platform != "cpu"}),
        "hostname": platform.node(),
    }


def git_commit() -> str | None:
    """The commit of the dpsac source tree, with '-dirty' if it has uncommitted changes; None outside git."""
    src = Path(__file__).resolve().parent
    try:
        head = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(src), "status", "--porcelain", "--", "."],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("-dirty" if dirty else "")


def provenance(cfg: Config, resolved_extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "config": cfg.to_dict(),
        "derived": resolved_extra,
        "versions": versions(cfg),
        "lock": lock(),
        "hardware": hardware(),
        "git_commit": git_commit(),
        "command": sys.argv,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }


# --- opening a run directory


def check_writable(out: Path) -> None:
    """Fail early, before anything is written, if ``out`` cannot hold run directories."""
    probe = out
    while not probe.exists():
        probe = probe.parent
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"out={str(out)!r} is invalid: {str(probe)!r} is not a writable directory")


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


# --- checkpoints


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


class CheckpointWriteError(RuntimeError):
    """A checkpoint could not be written (a full disk, say); the previous ones are intact."""


def _meta_digest(meta: dict[str, Any]) -> str:
    return hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()


def save_checkpoint(run_dir: Path, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """Write checkpoint.tmp completely (fsynced, with checksums), then rotate it in.

    Two generations are kept: ``checkpoint`` and ``checkpoint.prev``. At every moment at least one
    complete checkpoint exists on disk, and a corrupt newest one can fall back to the one before it.
    """
    tmp, cur, prev = run_dir / CHECKPOINT_TMP, run_dir / CHECKPOINT, run_dir / CHECKPOINT_PREV
    try:
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        state_path = tmp / "state.safetensors"
        save_file({k: np.ascontiguousarray(v) for k, v in arrays.items()}, str(state_path))
        with open(state_path, "rb+") as f:
            os.fsync(f.fileno())
        atomic_write_json(
            tmp / "meta.json", {"meta": meta, "sha256_state": _sha256(state_path), "sha256_meta": _meta_digest(meta)}
        )
        _fsync_dir(tmp)
    except (OSError, SafetensorError) as e:  # safetensors reports a failed write as its own error
        shutil.rmtree(tmp, ignore_errors=True)  # give the space back; the older checkpoints are untouched
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise CheckpointWriteError(
            f"could not write the checkpoint at step {meta.get('step')} in {str(run_dir)!r}: {reason}; "
            "the previous checkpoint is intact"
        ) from e
    if cur.exists():
        if prev.exists():
            shutil.rmtree(prev)
        os.replace(cur, prev)
    os.replace(tmp, cur)
    _fsync_dir(run_dir)


def _read_checkpoint(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays through safetensors, metadata through JSON: reading a checkpoint cannot run code."""
    envelope = read_json(path / "meta.json")
    if not isinstance(envelope, dict) or not isinstance(envelope.get("meta"), dict):
        raise ValueError(f"{path / 'meta.json'} is not a dpsac checkpoint's metadata")
    meta = envelope["meta"]
    if _meta_digest(meta) != envelope.get("sha256_meta"):
        raise ValueError(f"{path / 'meta.json'} does not match its checksum")
    state_path = path / "state.safetensors"
    if _sha256(state_path) != envelope.get("sha256_state"):
        raise ValueError(f"{state_path} does not match its checksum")
    return load_file(str(state_path)), meta


def find_checkpoint(run_dir: Path) -> Path | None:
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        if (run_dir / name / "meta.json").exists():
            return run_dir / name
    return None


def checkpoint_steps(run_dir: Path) -> list[int]:
    """The steps of the generations on disk, newest first, as their metadata says (not yet verified)."""
    steps = []
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        with contextlib.suppress(OSError, ValueError, KeyError, TypeError):
            steps.append(int(read_json(run_dir / name / "meta.json")["meta"]["step"]))
    return steps


def resumable_steps(held: Sequence[int]) -> set[int]:
    """The steps a seed of a population may resume at, from its ``checkpoint_steps``: those, and 0 (start
    again) where it holds none or only its first, so that a kill during the first checkpoints restarts."""
    return set(held) | ({0} if len(held) < 2 else set())


def load_checkpoint(run_dir: Path, step: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The newest valid checkpoint (at ``step``, if given); a corrupt one falls back to the one before, with a warning.

    A population resumes all its seeds at one step: a kill between two seeds' checkpoint writes leaves
    one seed a generation ahead, and ``step`` picks its previous generation.
    """
    errors = []
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        path = run_dir / name
        if not path.exists():
            continue
        try:
            arrays, meta = _read_checkpoint(path)
        except (OSError, ValueError, SafetensorError) as e:  # JSON and Unicode errors are ValueErrors
            errors.append(f"{name}: {e}")
            continue
        if step is not None and meta.get("step") != step:
            continue
        if errors:
            log.warning("%s; resuming from %s at step %s instead", errors[0], name, meta.get("step"))
        return arrays, meta
    at = "" if step is None else f" at step {step}"
    raise ConfigError(f"no valid checkpoint{at} in {str(run_dir)!r}" + (f" ({'; '.join(errors)})" if errors else ""))


# --- pytrees <-> named arrays


def flatten_named(tree: Any, prefix: str) -> dict[str, np.ndarray]:
    import jax

    leaves = jax.tree_util.tree_flatten_with_path(tree)[0]
    return {prefix + jax.tree_util.keystr(path): np.asarray(leaf) for path, leaf in leaves}


def unflatten_named(template: Any, arrays: dict[str, np.ndarray], prefix: str) -> Any:
    """Fill ``template``'s structure with the named arrays, checking every name, shape and dtype."""
    import jax

    paths, treedef = jax.tree_util.tree_flatten_with_path(template)
    leaves = []
    for path, leaf in paths:
        name = prefix + jax.tree_util.keystr(path)
        if name not in arrays:
            raise ValueError(f"checkpoint lacks {name!r}")
        a = arrays[name]
        if np.ndim(leaf) == 0 and a.shape == (1,):
            a = a.reshape(())  # safetensors stores scalars with shape [1]
        if a.shape != np.shape(leaf) or a.dtype != np.asarray(leaf).dtype:
            raise ValueError(
                f"checkpoint {name!r} is {a.dtype}{list(a.shape)}, expected "
                f"{np.asarray(leaf).dtype}{list(np.shape(leaf))}"
            )
        leaves.append(jax.numpy.asarray(a))
    return jax.tree_util.tree_unflatten(treedef, leaves)


# --- the recorder: what the training loop writes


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
        update_start: int,
        population: list[int] | None,
        purge_step: int | None,
    ) -> None:
        from dpsac.trackers import Trackers

        self.cfg, self.run_dir = cfg, run_dir
        self.update_start, self.population = update_start, population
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
                "steps_with_updates": max(clock.step - self.update_start, 0),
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


def truncate_logs(run_dir: Path, step: int) -> None:
    """Cut eval.csv and progress.csv back to ``step`` (0: header only), where a resumed run goes on from."""
    for name in ("eval.csv", "progress.csv"):
        CSVLog.truncate_after(run_dir / name, step)


def population_resume_step(seeds: Sequence[int], run_dirs: Sequence[Path]) -> int | None:
    """The step the runs of a population (one run: itself) resume at; None: start afresh.

    One run takes its newest checkpoint (``load_checkpoint`` falls back past a corrupt one). A population takes
    the newest step all its seeds hold a checkpoint of: a kill between two seeds' checkpoint writes leaves some a
    generation ahead, and they go back to their previous generation. A seed killed before its first checkpoint
    restarts the population from step 0.
    """
    held = [checkpoint_steps(d) for d in run_dirs]
    if len(run_dirs) == 1:
        return held[0][0] if held[0] else None
    common = set.intersection(*map(resumable_steps, held))
    if not common:
        where = ", ".join(f"seed {s}: {h or 'none'}" for s, h in zip(seeds, held, strict=True))
        raise ConfigError(
            f"cannot resume this population: its seeds hold checkpoints at different steps ({where}); "
            "resume each seed alone with --seed K --resume"
        )
    step = max(common)
    return None if step == 0 else step
