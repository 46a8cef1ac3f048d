"""A population's checkpoint: each seed's agent state, buffer, acting key and counters into its own run
directory (an ordinary run's checkpoint), and back."""

from __future__ import annotations

import logging
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from dpsac import runs
from dpsac.buffer import DeviceStore
from dpsac.config import ConfigError
from dpsac.train.lanes import Lane

log = logging.getLogger("dpsac")


def save(
    lanes: Sequence[tuple[int, Lane]],
    state: Any,
    act_key: Any,
    store: DeviceStore | None,
    clock: runs.Clock,
    lane_of: Callable[[Any, int], Any],
) -> None:
    """Each live seed's checkpoint, written through its recorder."""
    for i, lane in lanes:
        arrays = runs.flatten_named(lane_of(state, i), "agent")
        contents = lane.buffer.state_arrays() if store is None else store.lane_arrays(i, lane.buffer.size)
        arrays.update({f"buffer.{k}": v for k, v in contents.items()})
        arrays["act_key"] = np.asarray(act_key[i])
        meta = {
            "episode": lane.episode,
            "last_eval": lane.last_eval,
            "buffer": lane.buffer.state_meta(),
            "warmup_rng": lane.warmup_rng.bit_generator.state,
        }
        lane.record.checkpoint(clock, arrays, meta)


def restore(
    lanes: Sequence[Lane], state: Any, store: DeviceStore | None, lane_of: Callable[[Any, int], Any]
) -> tuple[Any, Any, runs.Clock] | None:
    """The state, acting keys and clock at the checkpoint every seed holds (``runs.population_resume_step``),
    the lanes' buffers, generators and episodes restored and their logs cut back to it; None: start afresh."""
    import jax
    import jax.numpy as jnp

    step = runs.population_resume_step([lane.cfg.seed for lane in lanes], [lane.run_dir for lane in lanes])
    if step is None:
        # killed before a first checkpoint: nothing to continue, so start again and keep no stale rows
        for lane in lanes:
            log.warning("%s has no checkpoint to continue: starting it again from step 0", lane.run_dir)
            runs.truncate_logs(lane.run_dir, 0)
        return None
    states, act_keys, metas = [], [], []
    for i, lane in enumerate(lanes):
        # one seed alone takes its newest valid checkpoint (falling back past a corrupt one)
        arrays, meta = runs.load_checkpoint(lane.run_dir, step if len(lanes) > 1 else None)
        if len(lanes) > 1 and runs.checkpoint_steps(lane.run_dir)[0] != step:
            log.warning("%s goes back to its checkpoint at step %d, where all seeds have one", lane.run_dir, step)
        try:
            states.append(runs.unflatten_named(lane_of(state, i), arrays, "agent"))
            contents = {k[len("buffer.") :]: v for k, v in arrays.items() if k.startswith("buffer.")}
            lane.buffer.load_state(contents, meta["buffer"])
            if store is not None:
                store.load_lane(i, contents)
            act_keys.append(jnp.asarray(arrays["act_key"]))
            lane.warmup_rng.bit_generator.state = meta["warmup_rng"]
            # the interrupted episode cannot be restored (the simulator's state is not saved): start the next one
            episode, last_eval = int(meta["episode"]) + 1, meta["last_eval"]
        except (KeyError, ValueError, TypeError, OverflowError) as e:
            raise ConfigError(f"the checkpoint in {str(lane.run_dir)!r} does not fit this configuration: {e}") from e
        lane.episode, lane.last_eval = episode, last_eval
        metas.append(meta)
    meta = metas[0]
    clock = runs.Clock(int(meta["step"]), float(meta["train_time"]), meta["compile_s"])
    for lane in lanes:
        runs.truncate_logs(lane.run_dir, clock.step)
        log.info("resumed %s at step %d", lane.run_dir, clock.step)
    return jax.tree.map(lambda *xs: jnp.stack(xs), *states), jnp.stack(act_keys), clock
