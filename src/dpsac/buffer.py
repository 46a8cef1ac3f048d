"""A preallocated replay buffer D of (obs, act, rew, next_obs, terminated), with its own generator.

Storage is float32 on the host; sampling is one vectorised draw of indices and one gather per field.
Its full state (contents, write position, generator) round-trips through plain arrays and JSON, so a
resumed run samples the same minibatches an uninterrupted one would.

With ``stored=False`` the buffer keeps its bookkeeping only (write position, size, generator) and the
contents live on the accelerator (``DeviceStore``): the same slots are written and the same indices drawn,
so a run's minibatches do not depend on where its buffer lives.

A population's buffers, one per seed, have one interface wherever their contents live (``Buffers``:
``HostBuffers`` or ``DeviceBuffers``, as ``make_buffers`` picks), so that the trainer has one update path.
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np

from dpsac.config import Config

FIELDS = ("obs", "act", "rew", "next_obs", "terminated")
# one transition, by field: obs [obs_dim], act [act_dim], rew and terminated scalars, next_obs [obs_dim]
Transition = Mapping[str, Any]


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


def buffer_on_device(cfg: Config) -> bool:
    """Config.buffer_device resolved: auto puts the buffer on the device where JAX runs on a GPU."""
    if cfg.buffer_device != "auto":
        return cfg.buffer_device == "device"
    import jax

    return jax.default_backend() not in ("cpu",)


def batch_spec(batch_size: int, obs_dim: int, act_dim: int) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
    """Shape and dtype of each field of a minibatch, without drawing one."""
    return {f: ((batch_size, *s), np.dtype(np.float32)) for f, s in field_shapes(obs_dim, act_dim).items()}


class Buffers(Protocol):
    """A population's replay buffers D, one per seed, wherever their contents live.

    ``add`` stores a step's transitions; ``draw`` takes what the jitted update is given, and ``gather`` (traced
    inside it) makes each seed's minibatch of it; ``state`` and ``load`` round-trip one seed's buffer through
    its checkpoint, in the same arrays wherever it lived.
    """

    def add(self, transitions: Mapping[int, Transition]) -> None:
        """Each seed's transition of this step, by its index in the population (the seeds still training)."""
        ...

    def draw(self, updates: int, batch_size: int) -> Any:
        """Every seed's minibatch slots, U draws of B where ``updates`` U > 1, drawn from its own generator."""
        ...

    @staticmethod
    def gather(drawn: Any) -> dict[str, Any]:
        """The minibatches [S, B, ...] ([S, U, B, ...]) of what ``draw`` gave (traceable)."""
        ...

    def state(self, i: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        """Seed ``i``'s buffer for its checkpoint: the filled part of its contents, and its bookkeeping."""
        ...

    def load(self, i: int, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        """Seed ``i``'s buffer from its checkpoint (ValueError or KeyError where they do not fit)."""
        ...


class HostBuffers:
    """The buffers' contents in host memory: each minibatch is gathered there and sent to the update whole."""

    def __init__(self, seeds: Sequence[int], capacity: int, obs_dim: int, act_dim: int) -> None:
        self.buffers = [ReplayBuffer(capacity, obs_dim, act_dim, seed) for seed in seeds]

    def add(self, transitions: Mapping[int, Transition]) -> None:
        for i, t in transitions.items():
            self.buffers[i].add(**t)

    def draw(self, updates: int, batch_size: int) -> dict[str, np.ndarray]:
        per_seed = []
        for buffer in self.buffers:
            draws = [buffer.sample(batch_size) for _ in range(updates)]  # in the order U separate updates draw them
            per_seed.append(draws[0] if updates == 1 else {k: np.stack([d[k] for d in draws]) for k in draws[0]})
        return {k: np.stack([p[k] for p in per_seed]) for k in per_seed[0]}

    @staticmethod
    def gather(drawn: Any) -> dict[str, Any]:
        return drawn  # gathered on the host by ``draw``

    def state(self, i: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return self.buffers[i].state_arrays(), self.buffers[i].state_meta()

    def load(self, i: int, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        self.buffers[i].load_state(arrays, meta)


class DeviceBuffers:
    """The buffers' contents on the accelerator (``DeviceStore``), each seed's bookkeeping and generator on the
    host (``ReplayBuffer(stored=False)``): per step only the new transitions and the minibatches' indices cross."""

    def __init__(self, seeds: Sequence[int], capacity: int, obs_dim: int, act_dim: int) -> None:
        import jax

        self.buffers = [ReplayBuffer(capacity, obs_dim, act_dim, seed, stored=False) for seed in seeds]
        self.store = DeviceStore(len(seeds), capacity, obs_dim, act_dim)
        # a call of its own, the store donated: traced into the update, XLA copied the whole store every step
        self._insert = jax.jit(DeviceStore.insert, donate_argnums=0)
        self._last: list[Transition] = [{} for _ in seeds]  # each seed's last transition, and its slot
        self._slots = np.zeros(len(seeds), np.int32)

    def add(self, transitions: Mapping[int, Transition]) -> None:
        for i, t in transitions.items():
            self._slots[i], self._last[i] = self.buffers[i].add(**t), t
        # a seed that no longer steps (diverged) has its last transition written again where it already is
        new = {f: np.stack([np.asarray(t[f], np.float32) for t in self._last]) for f in FIELDS}
        self.store.arrays = self._insert(self.store.arrays, new, self._slots.copy())

    def draw(self, updates: int, batch_size: int) -> tuple[dict[str, Any], np.ndarray]:
        per_seed = [np.stack([b.sample_indices(batch_size) for _ in range(updates)]) for b in self.buffers]
        return self.store.arrays, np.stack([p[0] if updates == 1 else p for p in per_seed])

    @staticmethod
    def gather(drawn: Any) -> dict[str, Any]:
        arrays, idx = drawn  # gathered where the buffer lives: only the indices crossed from the host
        return DeviceStore.gather(arrays, idx)

    def state(self, i: int) -> tuple[dict[str, np.ndarray], dict[str, Any]]:
        return self.store.lane_arrays(i, self.buffers[i].size), self.buffers[i].state_meta()

    def load(self, i: int, arrays: dict[str, np.ndarray], meta: dict[str, Any]) -> None:
        self.buffers[i].load_state(arrays, meta)  # checks the shapes, which the store trusts
        self.store.load_lane(i, arrays)


def make_buffers(cfg: Config, seeds: Sequence[int], obs_dim: int, act_dim: int) -> Buffers:
    """The population's buffers, on the device or the host as ``cfg.buffer_device`` resolves (``buffer_on_device``)."""
    where = DeviceBuffers if buffer_on_device(cfg) else HostBuffers
    return where(seeds, cfg.buffer_size, obs_dim, act_dim)
