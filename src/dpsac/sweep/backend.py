"""The backends: what every one implements (train the units it is given, say how each of their runs ended),
which there are, the checks of their options, and the one a sweep trains with."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterator, Sequence
from typing import Literal, Protocol, get_args

from dpsac.config import Config, ConfigError
from dpsac.sweep.grid import Plan
from dpsac.sweep.local import LocalRunner
from dpsac.sweep.ray import RayRunner, check_ray_installed, ray_connect
from dpsac.sweep.slurm import SlurmOptions, SlurmRunner, check_slurm
from dpsac.sweep.unit import Outcome

Backend = Literal["local", "ray", "slurm"]
BACKENDS: tuple[str, ...] = get_args(Backend)


class Runner(Protocol):
    """Where a sweep's units run (local worker processes, Ray tasks, Slurm jobs).

    ``train`` gets the units still to train (each a run, or a population of one configuration's seeds), trains
    each with ``unit.run_unit`` in a process of its own, reports each run's end through ``report`` as it comes,
    and returns one ``Outcome`` per run, in any order. A backend that only submits (Slurm without --wait)
    returns ``submitted``.
    """

    def train(self, units: Sequence[list[Config]], sweep_id: str, report: Callable[[str], None]) -> list[Outcome]: ...


def check_backend(
    backend: str = "local",
    workers: int | None = None,
    address: str | None = None,
    gpus_per_run: float = 0.0,
    slurm: SlurmOptions | None = None,
) -> None:
    """ConfigError for options that do not fit the backend, or for Ray where it is not installed."""
    if backend not in BACKENDS:
        raise ConfigError(f"backend={backend!r} is invalid: must be one of {', '.join(BACKENDS)}")
    if workers is not None and (not isinstance(workers, int) or workers < 1):
        raise ConfigError(f"workers={workers!r} is invalid: must be a positive integer")
    if not (isinstance(gpus_per_run, int | float) and gpus_per_run >= 0):
        raise ConfigError(f"gpus_per_run={gpus_per_run!r} is invalid: must be a non-negative number")
    if backend == "local" and (address is not None or gpus_per_run):
        raise ConfigError("--address and --gpus-per-run are for --backend ray or slurm")
    if backend != "local" and workers is not None:
        raise ConfigError(f"--workers is for --backend local ({backend} places runs by their --cpus-per-run)")
    if backend != "ray" and address is not None:
        raise ConfigError("--address is for --backend ray")
    if backend != "slurm" and slurm is not None:
        raise ConfigError("the --slurm-* options and --wait are for --backend slurm")
    if backend == "ray":
        check_ray_installed()
    if backend == "slurm":
        check_slurm(slurm or SlurmOptions(), gpus_per_run)


@contextlib.contextmanager
def open_runner(
    p: Plan,
    backend: Backend = "local",
    workers: int | None = None,
    address: str | None = None,
    gpus_per_run: float = 0.0,
    slurm: SlurmOptions | None = None,
) -> Iterator[Runner]:
    """The runner of ``backend`` for the plan's runs, its options checked first; a Ray cluster is left on exit."""
    check_backend(backend, workers, address, gpus_per_run, slurm)
    ray = ray_connect(address) if backend == "ray" else None  # a cluster out of reach: nothing written yet
    runner: Runner
    if ray is not None:
        runner = RayRunner(ray, p.cpus_per_run, gpus_per_run)
    elif backend == "slurm":
        runner = SlurmRunner(slurm or SlurmOptions(), p.out, p.cpus_per_run, gpus_per_run)
    else:
        runner = LocalRunner(workers, p.cpus_per_run)
    try:
        yield runner
    finally:
        if ray is not None:
            ray.shutdown()
