"""The replay buffer on the device (``buffer_device="device"``) against the host's: the same slots written, the
same indices drawn, so the same results; checkpoints that either can resume. (A real Hopper-v5 run, with its
terminations and truncations, is compared in test_train.py.)"""

from __future__ import annotations

import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dpsac import Config, train
from dpsac.buffer import FIELDS, DeviceBuffers, DeviceStore, HostBuffers, ReplayBuffer
from dpsac.train import train_population

from helpers import read_rows, without

TOY: dict[str, Any] = dict(
    env="toy_envs:PointEnv", exploration_steps=100, batch_size=32, hidden=(16, 16), eval_every=100,
    eval_episodes=1, log_every=50, checkpoint_every=100,
)  # fmt: skip


def same_results(a: Path, b: Path) -> None:
    assert without(read_rows(a / "eval.csv"), "wall_time") == without(read_rows(b / "eval.csv"), "wall_time")
    assert without(read_rows(a / "progress.csv"), "wall_time", "sps") == without(
        read_rows(b / "progress.csv"), "wall_time", "sps"
    )


def test_the_store_writes_the_slots_and_gathers_the_indices_the_host_buffer_does() -> None:
    import jax.numpy as jnp

    host = [ReplayBuffer(8, 3, 2, seed=s) for s in (0, 1)]
    device = [ReplayBuffer(8, 3, 2, seed=s, stored=False) for s in (0, 1)]
    store = DeviceStore(2, 8, 3, 2)
    rng = np.random.default_rng(0)
    for _ in range(11):  # past the capacity: the oldest slots are overwritten alike
        new = {
            "obs": rng.normal(size=(2, 3)).astype(np.float32),
            "act": rng.normal(size=(2, 2)).astype(np.float32),
            "rew": rng.normal(size=2).astype(np.float32),
            "next_obs": rng.normal(size=(2, 3)).astype(np.float32),
            "terminated": (rng.uniform(size=2) < 0.3).astype(np.float32),
        }
        slots = [d.add(*(new[f][i] for f in FIELDS)) for i, d in enumerate(device)]
        assert slots == [h.add(*(new[f][i] for f in FIELDS)) for i, h in enumerate(host)]
        store.arrays = DeviceStore.insert(store.arrays, {f: jnp.asarray(v) for f, v in new.items()}, jnp.asarray(slots))
    idx = np.stack([d.sample_indices(5) for d in device])
    batch = DeviceStore.gather(store.arrays, jnp.asarray(idx))
    for i, h in enumerate(host):
        expected = h.sample(5)
        for f in FIELDS:
            np.testing.assert_array_equal(np.asarray(batch[f][i]), expected[f])
        np.testing.assert_array_equal(store.lane_arrays(i, h.size)[f], h.state_arrays()[f])
    assert device[0].nbytes == 0  # the bookkeeping alone: no contents on the host


def test_host_and_device_buffers_give_the_update_the_same_minibatches_through_one_interface() -> None:
    """What the trainer sees of a population's buffers (add, draw, gather, state, load) is the same on both sides,
    a seed that stops stepping (diverged) included, and a checkpoint of either loads into the other."""
    import jax

    host, device = HostBuffers([0, 1], 8, 3, 2), DeviceBuffers([0, 1], 8, 3, 2)
    rng = np.random.default_rng(0)
    for step in range(11):  # past the capacity; seed 1 stops stepping after step 8
        transitions = {
            i: {
                "obs": rng.normal(size=3).astype(np.float32),
                "act": rng.normal(size=2).astype(np.float32),
                "rew": float(rng.normal()),
                "next_obs": rng.normal(size=3).astype(np.float32),
                "terminated": bool(rng.uniform() < 0.3),
            }
            for i in (0, 1)
            if i == 0 or step <= 8
        }
        host.add(transitions)
        device.add(transitions)
    for updates in (1, 3):
        got_host = jax.jit(host.gather)(host.draw(updates, 5))
        got_device = jax.jit(device.gather)(device.draw(updates, 5))
        for f in FIELDS:
            assert got_host[f].shape[:2] == ((2, 5) if updates == 1 else (2, 3))
            np.testing.assert_array_equal(np.asarray(got_host[f]), np.asarray(got_device[f]))
    for i in (0, 1):
        (h_arrays, h_meta), (d_arrays, d_meta) = host.state(i), device.state(i)
        assert h_meta == d_meta
        for f in FIELDS:
            np.testing.assert_array_equal(h_arrays[f], d_arrays[f])
    back = DeviceBuffers([0, 1], 8, 3, 2)
    for i in (0, 1):
        back.load(i, *host.state(i))
    np.testing.assert_array_equal(
        np.asarray(back.gather(back.draw(1, 4))["obs"]), np.asarray(host.gather(host.draw(1, 4))["obs"])
    )


@pytest.mark.slow  # 4 short runs, compile-bound: in CI's slow step, to keep the fast suite under 3 minutes
def test_a_population_with_its_buffers_on_the_device_gives_the_host_buffers_results(tmp_path: Path) -> None:
    cfg = Config(algo="sac", total_steps=300, **TOY)
    host = train_population(cfg.replace(out=str(tmp_path / "host")), [0, 1], progress=False)
    device = train_population(cfg.replace(out=str(tmp_path / "dev"), buffer_device="device"), [0, 1], progress=False)
    for a, b in zip(host, device, strict=True):
        same_results(a, b)


@pytest.mark.slow  # 5 short runs, compile-bound: in CI's slow step
def test_a_checkpoint_resumes_with_the_buffer_on_either_side(tmp_path: Path) -> None:
    """The checkpoint holds the same arrays wherever the buffer lived: a run checkpointed on the host goes on
    with its buffer on the device (and back) exactly as it would have on the host."""
    cfg = Config(algo="dpsac", out=str(tmp_path / "a"), total_steps=300, **TOY)
    d = train(cfg, progress=False)
    twin = tmp_path / "b" / d.relative_to(tmp_path / "a")
    shutil.copytree(d, twin)
    train(cfg.replace(total_steps=600), resume=True, progress=False)
    train(cfg.replace(total_steps=600, out=str(tmp_path / "b"), buffer_device="device"), resume=True, progress=False)
    same_results(d, twin)
    # and from the device's checkpoint back to the host
    train(cfg.replace(total_steps=700), resume=True, progress=False)
    train(cfg.replace(total_steps=700, out=str(tmp_path / "b")), resume=True, progress=False)
    same_results(d, twin)


def test_auto_keeps_the_buffer_on_the_host_where_jax_runs_on_the_cpu() -> None:
    from dpsac.buffer import buffer_on_device

    assert not buffer_on_device(Config())  # the tests run JAX on the CPU (conftest)
    assert buffer_on_device(Config(buffer_device="device")) and not buffer_on_device(Config(buffer_device="host"))
