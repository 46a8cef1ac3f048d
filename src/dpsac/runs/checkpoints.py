"""Checkpoints: arrays through safetensors and metadata through JSON, each checked by its digest on reading."""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from safetensors import SafetensorError
from safetensors.numpy import load_file, save_file

from dpsac.config import ConfigError
from dpsac.runs.files import CSVLog, WriteError, atomic_write_json, free_space, fsync_dir

log = logging.getLogger("dpsac")

CHECKPOINT, CHECKPOINT_PREV, CHECKPOINT_TMP = "checkpoint", "checkpoint.prev", "checkpoint.tmp"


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
        fsync_dir(tmp)
    except (OSError, SafetensorError) as e:  # safetensors reports a failed write as its own error
        shutil.rmtree(tmp, ignore_errors=True)  # give the space back; the older checkpoints are untouched
        reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
        raise CheckpointWriteError(
            f"could not write the checkpoint at step {meta.get('step')} in {str(run_dir)!r}: {reason} "
            f"({free_space(run_dir)} free on its disk); the previous checkpoint is intact"
        ) from e
    if cur.exists():
        if prev.exists():
            shutil.rmtree(prev)
        os.replace(cur, prev)
    os.replace(tmp, cur)
    fsync_dir(run_dir)


class _Unusable(ValueError):
    """Why one generation cannot be resumed from: its message names the file, ``short`` says it within the
    generation (for a list of them)."""

    def __init__(self, message: str, short: str) -> None:
        super().__init__(message)
        self.short = short


def _damaged(path: Path, why: str) -> _Unusable:
    return _Unusable(f"{path} {why}", f"{path.name} {why}")


def _reason(e: OSError) -> str:
    return e.strerror or str(e)


def _read_envelope(path: Path) -> dict[str, Any]:
    """The meta.json of the generation ``path``, its metadata checked against its digest and for the clock's
    counters; _Unusable naming the file where it is not what ``save_checkpoint`` wrote."""
    meta_path = path / "meta.json"
    try:
        envelope = json.loads(meta_path.read_bytes())
    except FileNotFoundError:
        raise _damaged(meta_path, "is missing") from None
    except OSError as e:
        raise _damaged(meta_path, f"cannot be read ({_reason(e)})") from None
    except (ValueError, RecursionError) as e:  # JSON's errors, and bytes that are no text, are ValueErrors
        raise _damaged(meta_path, f"is damaged: not JSON ({e})") from None
    meta = envelope.get("meta") if isinstance(envelope, dict) else None
    if not isinstance(meta, dict):
        raise _damaged(meta_path, "is not a dpsac checkpoint's metadata")
    if _meta_digest(meta) != envelope.get("sha256_meta"):
        raise _damaged(meta_path, "does not match its checksum")
    step, train_time, compile_s = meta.get("step"), meta.get("train_time"), meta.get("compile_s")
    if not (
        type(step) is int
        and step >= 0
        and type(train_time) in (int, float)
        and (compile_s is None or type(compile_s) in (int, float))
    ):
        raise _damaged(meta_path, "lacks the clock's step, train_time or compile_s")
    return envelope


def _read_checkpoint(path: Path) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """Arrays through safetensors, metadata through JSON: reading a checkpoint cannot run code."""
    envelope = _read_envelope(path)
    state_path = path / "state.safetensors"
    try:
        digest = _sha256(state_path)
    except FileNotFoundError:
        raise _damaged(state_path, "is missing") from None
    except OSError as e:
        raise _damaged(state_path, f"cannot be read ({_reason(e)})") from None
    if digest != envelope.get("sha256_state"):
        raise _damaged(state_path, "does not match its checksum")
    try:
        return load_file(str(state_path)), envelope["meta"]
    except (OSError, SafetensorError) as e:  # a file its checksum was made for, but not arrays
        raise _damaged(state_path, f"is not a safetensors file ({e})") from None


def find_checkpoint(run_dir: Path) -> Path | None:
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        if (run_dir / name / "meta.json").exists():
            return run_dir / name
    return None


def checkpoint_steps(run_dir: Path) -> list[int]:
    """The steps of the generations on disk whose metadata is intact, newest first (their arrays not yet
    verified)."""
    steps = []
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        with contextlib.suppress(_Unusable):
            steps.append(int(_read_envelope(run_dir / name)["meta"]["step"]))
    return steps


def resumable_steps(held: Sequence[int]) -> set[int]:
    """The steps a seed of a population may resume at, from its ``checkpoint_steps``: those, and 0 (start
    again) where it holds none or only its first, so that a kill during the first checkpoints restarts."""
    return set(held) | ({0} if len(held) < 2 else set())


def _status_step(run_dir: Path) -> int | None:
    """The step the run's status.json says it reached; None where it says none (it only adds to a message)."""
    try:
        status = json.loads((run_dir / "status.json").read_bytes())
    except (OSError, ValueError, RecursionError):
        return None
    step = status.get("step") if isinstance(status, dict) else None
    return step if type(step) is int else None


def _newest_missing(run_dir: Path) -> _Unusable:
    """checkpoint/ gone while checkpoint.prev/ is there: only a rotation makes checkpoint.prev, out of the
    newer checkpoint, so the run's newest is lost (deleted, or a kill between the rotation's two renames)."""
    step = _status_step(run_dir)
    reached = f" (its status.json had reached step {step})" if step is not None else ""
    return _Unusable(f"{run_dir / CHECKPOINT}, the run's newest checkpoint, is missing{reached}", f"missing{reached}")


def load_checkpoint(run_dir: Path, step: int | None = None) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
    """The newest valid checkpoint (at ``step``, if given); a corrupt or missing one falls back to the one before,
    with a warning that names what is wrong with it and the step the run resumes from.

    A population resumes all its seeds at one step: a kill between two seeds' checkpoint writes leaves
    one seed a generation ahead, and ``step`` picks its previous generation.
    """
    errors: list[tuple[str, _Unusable]] = []
    for name in (CHECKPOINT, CHECKPOINT_PREV):
        path = run_dir / name
        if not path.exists():
            if name == CHECKPOINT and (run_dir / CHECKPOINT_PREV).exists():
                errors.append((name, _newest_missing(run_dir)))
            continue
        try:
            arrays, meta = _read_checkpoint(path)
        except _Unusable as e:
            errors.append((name, e))
            continue
        if step is not None and meta["step"] != step:
            continue
        if errors:
            log.warning("%s; resuming from %s at step %d instead", errors[0][1], name, meta["step"])
        return arrays, meta
    at = "" if step is None else f" at step {step}"
    why = f" ({'; '.join(f'{name}: {e.short}' for name, e in errors)})" if errors else ""
    raise ConfigError(
        f"no valid checkpoint{at} in {str(run_dir)!r}{why}; --overwrite starts the run again, from step 0"
    )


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


def truncate_logs(run_dir: Path, step: int) -> None:
    """Cut eval.csv and progress.csv back to ``step`` (0: header only), where a resumed run goes on from."""
    for name in ("eval.csv", "progress.csv"):
        try:
            CSVLog.truncate_after(run_dir / name, step)
        except WriteError:
            raise  # a full disk is no damage: its own line says so
        except (OSError, ValueError, OverflowError) as e:  # bytes that are no text, a step that is no number
            raise ConfigError(f"cannot resume {str(run_dir)!r}: its {name} is damaged ({e})") from None


def population_resume_step(seeds: Sequence[int], run_dirs: Sequence[Path]) -> int | None:
    """The step the runs of a population (one run: itself) resume at; None: start afresh.

    One run takes its newest checkpoint (``load_checkpoint`` falls back past a corrupt one). A population takes
    the newest step all its seeds hold a checkpoint of: a kill between two seeds' checkpoint writes leaves some a
    generation ahead, and they go back to their previous generation. A seed killed before its first checkpoint
    restarts the population from step 0.
    """
    held = [checkpoint_steps(d) for d in run_dirs]
    if len(run_dirs) == 1:
        if not held[0] and any((run_dirs[0] / name).exists() for name in (CHECKPOINT, CHECKPOINT_PREV)):
            load_checkpoint(run_dirs[0])  # checkpoints, none of them intact: raises, saying what is wrong with each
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
