"""A preallocated replay buffer D of (obs, act, rew, next_obs, terminated), with its own generator.

Storage is float32 on the host; sampling is one vectorised draw of indices and one gather per field.
Its full state (contents, write position, generator) round-trips through plain arrays and JSON, so a
resumed run samples the same minibatches an uninterrupted one would.

With ``stored=False`` the buffer keeps its bookkeeping only (write position, size, generator) and the
contents live on the accelerator (``DeviceStore``): the same slots are written and the same indices drawn,
so a run's minibatches do not depend on where its buffer lives.
"""

from __future__ import annotations

import json
from typing import Any

import numpy as np

FIELDS = ("obs", "act", "rew", "next_obs", "terminated")


def field_shapes(obs_dim: int, act_dim: int) -> dict[str, tuple[int, ...]]:
    """Each field's shape per transition."""
    return {"obs": (obs_dim,), "act": (act_dim,), "rew": (), "next_obs": (obs_dim,), "terminated": ()}


class ReplayBuffer:
    def __init__(self, capacity: int, obs_dim: int, act_dim: int, seed: int, stored: bool = True) -> None:
        self.capacity = capacity
        self.stored = stored
        # without storage, zero-length arrays keep the fields' shapes and dtypes (batch_spec)
        rows = capacity if stored else 0
        shapes = field_shapes(obs_dim, act_dim)
        self.obs = np.zeros((rows, *shapes["obs"]), np.float32)
        self.act = np.zeros((rows, *shapes["act"]), np.float32)
        self.rew = np.zeros((rows,), np.float32)
        self.next_obs = np.zeros((rows, *shapes["next_obs"]), np.float32)
        # termination only: a time-limit truncation is stored as 0 so that it bootstraps
        self.terminated = np.zeros((rows,), np.float32)
        self.ptr = 0
        self.size = 0
        self.rng = np.random.Generator(np.random.PCG64(seed))

    def __len__(self) -> int:
        return self.size

    @property
    def nbytes(self) -> int:
        return sum(getattr(self, f).nbytes for f in FIELDS)

    def add(self, obs: np.ndarray, act: np.ndarray, rew: float, next_obs: np.ndarray, terminated: bool) -> int:
        """Store a transition (where ``stored``) and return its slot."""
        i = self.ptr
        if self.stored:
            self.obs[i] = obs
            self.act[i] = act
            self.rew[i] = rew
            self.next_obs[i] = next_obs
            self.terminated[i] = float(terminated)
        self.ptr = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)
        return i

    def sample_indices(self, batch_size: int) -> np.ndarray:
        """A minibatch's slots, drawn uniformly with replacement, as SAC's and TD3's reference code do."""
        return self.rng.integers(0, self.size, size=batch_size)

    def sample(self, batch_size: int) -> dict[str, np.ndarray]:
        idx = self.sample_indices(batch_size)
        return {f: getattr(self, f)[idx] for f in FIELDS}

    def batch_spec(self, batch_size: int) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """Shape and dtype of each field of a minibatch, without drawing one."""
        return {f: ((batch_size, *getattr(self, f).shape[1:]), getattr(self, f).dtype) for f in FIELDS}

    # --- checkpointing: arrays for safetensors, the rest as JSON-able data
    def state_arrays(self) -> dict[str, np.ndarray]:
        # Only the filled part is saved: a young run's checkpoint stays small.
        assert self.stored, "the contents are in the DeviceStore"
        return {f: np.ascontiguousarray(getattr(self, f)[: self.size]) for f in FIELDS}

    def state_meta(self) -> dict[str, Any]:
        return {
            "ptr": self.ptr,
            "size": self.size,
            "capacity": self.capacity,
            "rng": json.loads(json.dumps(self.rng.bit_generator.state)),
        }

    def load_state(self, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Restore the bookkeeping, and the contents where ``stored`` (checked either way)."""
        if meta["capacity"] != self.capacity:
            raise ValueError(f"buffer capacity {meta['capacity']} in checkpoint, {self.capacity} configured")
        size = int(meta["size"])
        for f in FIELDS:
            a = arrays[f]
            dest = getattr(self, f)
            if a.shape[0] != size or a.shape[1:] != dest.shape[1:]:
                raise ValueError(f"buffer field {f!r} has shape {a.shape}, expected ({size}, *{dest.shape[1:]})")
            if self.stored:
                dest[:size] = a
        self.size = size
        self.ptr = int(meta["ptr"])
        self.rng.bit_generator.state = meta["rng"]


class DeviceStore:
    """The contents of a population's buffers on the accelerator: each field [S, capacity, ...] float32.

    ``insert`` (in place, the store donated) and ``gather`` (inside the jitted update) run where the networks
    are: per environment step only the new transitions and the minibatch's indices cross from the host, and
    nothing is sent back. The slots and indices come from each seed's ``ReplayBuffer(stored=False)``, which
    keeps the bookkeeping and the generator.
    """

    def __init__(self, n_seeds: int, capacity: int, obs_dim: int, act_dim: int) -> None:
        import jax.numpy as jnp

        shapes = field_shapes(obs_dim, act_dim)
        self.arrays = {f: jnp.zeros((n_seeds, capacity, *shape), jnp.float32) for f, shape in shapes.items()}

    @staticmethod
    def insert(arrays: dict[str, Any], new: dict[str, Any], slots: Any) -> dict[str, Any]:
        """Write each seed's new transition ``new[f]`` [S, ...] at its slot ``slots`` [S] (traceable)."""
        import jax.numpy as jnp

        lanes = jnp.arange(slots.shape[0])
        return {f: arrays[f].at[lanes, slots].set(new[f]) for f in FIELDS}

    @staticmethod
    def gather(arrays: dict[str, Any], idx: Any) -> dict[str, Any]:
        """Each seed's minibatch at ``idx`` [S, B] (or [S, U, B]): {field: [S, B, ...]} (traceable)."""
        import jax.numpy as jnp

        lanes = jnp.arange(idx.shape[0]).reshape((-1,) + (1,) * (idx.ndim - 1))
        return {f: arrays[f][lanes, idx] for f in FIELDS}

    def lane_arrays(self, i: int, size: int) -> dict[str, np.ndarray]:
        """Seed ``i``'s filled part, as ``ReplayBuffer.state_arrays`` gives it (for its checkpoint)."""
        import jax

        return {f: np.asarray(jax.device_get(self.arrays[f][i, :size])) for f in FIELDS}

    def load_lane(self, i: int, arrays: dict[str, np.ndarray]) -> None:
        """Seed ``i``'s contents from a checkpoint (``ReplayBuffer.load_state`` has checked the shapes)."""
        import jax.numpy as jnp

        for f in FIELDS:
            n = arrays[f].shape[0]
            self.arrays[f] = self.arrays[f].at[i, :n].set(jnp.asarray(arrays[f]))
