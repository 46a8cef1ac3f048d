"""The trainer's carried state for an exact resume: each seed's agent state, buffer, acting key, counters, the
loop's carry and the episode under way into its own run directory (an ordinary run's checkpoint), and back."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dpsac import runs
from dpsac.buffer import Buffers
from dpsac.config import ConfigError
from dpsac.runs.window import Window
from dpsac.train.lanes import Lane, stack

log = logging.getLogger("dpsac")


@dataclass
class Carry:
    """What the loop carries from one step to the next beside the agent: the actions the last update sampled for
    the next step (None before learning), the metric window and the updates counted since the last log row."""

    sampled: Any
    window: Window
    updates: int
    window_step: int
    window_time: float


@dataclass
class Restored:
    """A resumed population: its stacked state and acting keys, its clock, and the loop's carry (None from a
    checkpoint written before checkpoints held it: the loop then starts its window afresh)."""

    state: Any
    act_key: Any
    clock: runs.Clock
    carry: Carry | None


def save(
    lanes: Sequence[tuple[int, Lane]],
    state: Any,
    act_key: Any,
    buffers: Buffers,
    clock: runs.Clock,
    lane_of: Callable[[Any, int], Any],
    carry: Carry,
) -> None:
    """Each live seed's checkpoint, written through its recorder."""
    for i, lane in lanes:
        arrays = runs.flatten_named(lane_of(state, i), "agent")
        contents, buffer_meta = buffers.state(i)
        arrays.update({f"buffer.{k}": v for k, v in contents.items()})
        arrays["act_key"] = np.asarray(act_key[i])
        for k, (sums, counts) in carry.window.items():
            arrays[f"window.{k}.sum"], arrays[f"window.{k}.count"] = np.asarray(sums[i]), np.asarray(counts[i])
        if carry.sampled is not None:
            arrays["sampled"] = np.asarray(carry.sampled[i])
        meta: dict[str, Any] = {
            "episode": lane.episode,
            "last_eval": lane.last_eval,
            "buffer": buffer_meta,
            "warmup_rng": lane.warmup_rng.bit_generator.state,
            "loop": {
                "updates": carry.updates,
                "window_step": carry.window_step,
                "window_time": carry.window_time,
                "sampled": carry.sampled is not None,
            },
        }
        if lane.unsavable is None:
            task_arrays, meta["episode_state"] = lane.episode_state()
            arrays.update({f"task.{k}": v for k, v in task_arrays.items()})
        lane.record.checkpoint(clock, arrays, meta)


class _DoesNotFit(Exception):
    """A checkpoint that is intact but not this run's (another task, another configuration)."""


def restore(
    lanes: Sequence[Lane], state: Any, buffers: Buffers, lane_of: Callable[[Any, int], Any], window: Window
) -> Restored | None:
    """The population at the checkpoint every seed holds (``runs.population_resume_step``), its lanes' buffers,
    generators and episodes restored and their logs cut back to it; None: start afresh. A checkpoint that does not
    fit is refused in one line and the one before it is tried, as for a corrupt one."""
    step: int | None = runs.population_resume_step([lane.cfg.seed for lane in lanes], [lane.run_dir for lane in lanes])
    if step is None:
        # killed before a first checkpoint: nothing to continue, so start again and keep no stale rows
        for lane in lanes:
            log.warning("%s has no checkpoint to continue: starting it again from step 0", lane.run_dir)
            runs.truncate_logs(lane.run_dir, 0)
        return None
    held = set.intersection(*(set(runs.checkpoint_steps(lane.run_dir)) for lane in lanes))
    first = True
    while True:
        try:
            restored = _restore_at(None if first and len(lanes) == 1 else step, lanes, state, buffers, lane_of, window)
            break
        except _DoesNotFit as e:
            earlier = sorted((s for s in held if s < step), reverse=True)
            if not earlier:
                raise ConfigError(f"{e}; no earlier checkpoint to fall back to: --overwrite starts it again") from None
            log.warning("%s; resuming from the checkpoint at step %d instead", e, earlier[0])
            step, first = earlier[0], False
    for lane in lanes:
        runs.truncate_logs(lane.run_dir, restored.clock.step)
        if lane.resume_note:  # once the resume cannot fail any more
            log.warning("%s %s", lane.run_dir, lane.resume_note)
        log.info("resumed %s at step %d", lane.run_dir, restored.clock.step)
    return restored


def _restore_at(
    step: int | None,
    lanes: Sequence[Lane],
    state: Any,
    buffers: Buffers,
    lane_of: Callable[[Any, int], Any],
    window: Window,
) -> Restored:
    """The population at its checkpoint of ``step`` (None: one seed's newest valid one); _DoesNotFit naming the
    checkpoint where one is not this run's."""
    import jax
    import jax.numpy as jnp

    states, act_keys, metas, loaded = [], [], [], []
    for i, lane in enumerate(lanes):
        arrays, meta = runs.load_checkpoint(lane.run_dir, step)
        if step is not None and len(lanes) > 1 and runs.checkpoint_steps(lane.run_dir)[0] != step:
            log.warning("%s goes back to its checkpoint at step %d, where all seeds have one", lane.run_dir, step)
        try:
            states.append(runs.unflatten_named(lane_of(state, i), arrays, "agent"))
            contents = {k[len("buffer.") :]: v for k, v in arrays.items() if k.startswith("buffer.")}
            buffers.load(i, contents, meta["buffer"])
            act_keys.append(jnp.asarray(arrays["act_key"]))
            lane.warmup_rng.bit_generator.state = meta["warmup_rng"]
            if type(meta["episode"]) is not int or "last_eval" not in meta:
                raise TypeError("its episode count or last evaluation is missing")
        except (KeyError, ValueError, TypeError, OverflowError) as e:
            raise _DoesNotFit(
                f"the checkpoint at step {meta.get('step')} in {str(lane.run_dir)!r} does not fit this "
                f"configuration ({e})"
            ) from None
        metas.append(meta)
        loaded.append(arrays)
    for lane, meta, arrays in zip(lanes, metas, loaded, strict=True):
        _restore_episode(lane, arrays, meta)
        lane.last_eval = meta["last_eval"]
    meta = metas[0]
    clock = runs.Clock(int(meta["step"]), float(meta["train_time"]), meta["compile_s"])
    try:
        carry = _carry(metas, loaded, window)
    except (KeyError, ValueError, TypeError) as e:
        raise _DoesNotFit(
            f"the checkpoint at step {clock.step} in {str(lanes[0].run_dir)!r} does not fit ({e})"
        ) from None
    return Restored(jax.tree.map(lambda *xs: jnp.stack(xs), *states), jnp.stack(act_keys), clock, carry)


def _restore_episode(lane: Lane, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
    """The interrupted episode goes on where the checkpoint holds it; otherwise the next one starts afresh."""
    if "episode_state" in meta and lane.unsavable is None:
        task = {k[len("task.") :]: v for k, v in arrays.items() if k.startswith("task.")}
        try:
            lane.restore_episode(task, meta["episode_state"])
        except (ConfigError, KeyError, ValueError, TypeError) as e:
            raise _DoesNotFit(
                f"the task state in the checkpoint at step {meta['step']} in {str(lane.run_dir)!r} "
                f"does not fit this task ({e})"
            ) from None
        lane.episode, lane.resumed_episode, lane.resume_note = int(meta["episode"]), True, ""
        return
    why = lane.unsavable or "its checkpoint was written before dpsac saved the task's state"
    lane.episode, lane.resume_note = (
        int(meta["episode"]) + 1,
        f"resumes at step {meta['step']} in a fresh episode: {why}",
    )


def _carry(metas: Sequence[dict[str, Any]], arrays: Sequence[dict[str, np.ndarray]], template: Window) -> Carry | None:
    """The loop's carry, stacked over the seeds, its window in ``template``'s shapes (safetensors keeps a scalar
    as [1]); None where a checkpoint predates it."""
    import jax.numpy as jnp

    if any("loop" not in m for m in metas):
        return None
    loop = metas[0]["loop"]
    window = {}
    for k, (sums, counts) in template.items():
        shape = tuple(sums.shape[1:])
        window[k] = (
            jnp.asarray(stack([a[f"window.{k}.sum"].reshape(shape) for a in arrays]), sums.dtype),
            jnp.asarray(stack([a[f"window.{k}.count"].reshape(shape) for a in arrays]), counts.dtype),
        )
    sampled = stack([a["sampled"] for a in arrays]) if loop["sampled"] else None
    return Carry(sampled, window, int(loop["updates"]), int(loop["window_step"]), float(loop["window_time"]))
