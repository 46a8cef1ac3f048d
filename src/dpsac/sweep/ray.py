"""The Ray backend: each unit one Ray task, on a private local Ray or a cluster joined by address."""

from __future__ import annotations

import importlib.util
import os
from collections.abc import Callable, Sequence
from typing import Any

from dpsac.config import Config, ConfigError
from dpsac.sweep.records import first_line, run_name
from dpsac.sweep.unit import Outcome, describe_outcome, record_unit_crash, run_unit


def check_ray_installed() -> None:
    # looked up, not imported: Ray reads the environment that makes a local Ray bind to loopback at import
    if importlib.util.find_spec("ray") is None:
        raise ConfigError("backend='ray' needs Ray, which is not installed: pip install 'dpsac[ray]'")


def ray_connect(address: str | None) -> Any:
    """Join the cluster at ``address``, or start a private one on loopback; ConfigError when that fails."""
    check_ray_installed()
    os.environ.setdefault("RAY_USAGE_STATS_ENABLED", "0")  # no usage reports leave the machine
    if not address:
        # a private Ray bound to loopback only (ray.init's _node_ip_address cannot do it); Ray reads this at its
        # first import, so a process that imported it already listens on the machine's address instead
        os.environ.setdefault("RAY_ENABLE_WINDOWS_OR_OSX_CLUSTER", "0")
    import ray

    try:
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(include_dashboard=False, log_to_driver=False)
    except (ConnectionError, RuntimeError, ValueError) as e:
        raise ConfigError(f"address={address!r} is invalid: cannot start or reach a Ray cluster ({e})") from None
    return ray


def _run_ray(
    ray: Any,
    units: Sequence[list[Config]],
    sweep_id: str,
    cpus_per_run: int,
    gpus_per_run: float,
    report: Callable[[str], None],
) -> list[Outcome]:
    outcomes: list[Outcome] = []
    resources = ray.cluster_resources()
    report(
        f"ray: {resources.get('CPU', 0):.0f} CPUs, {resources.get('GPU', 0):.0f} GPUs; "
        f"this node at {ray.util.get_node_ip_address()}"
    )
    # max_calls=1: each run (or population) gets a fresh worker process, so its JAX threading and device
    # settings apply
    task = ray.remote(num_cpus=cpus_per_run, num_gpus=gpus_per_run, max_calls=1)(run_unit)
    pending = {task.remote([c.to_dict() for c in unit], sweep_id): unit for unit in units}
    n_runs = sum(map(len, units))
    what = f"{n_runs} runs" if n_runs == len(units) else f"{n_runs} runs in {len(units)} tasks (populations)"
    report(f"ray: {what} submitted, {cpus_per_run} CPU(s) and {gpus_per_run} GPU(s) each")
    try:
        while pending:
            (ref,), _ = ray.wait(list(pending), num_returns=1)
            unit = pending.pop(ref)
            try:
                got = [Outcome(**d) for d in ray.get(ref)]
            except ray.exceptions.RayError as e:
                got = record_unit_crash(unit, sweep_id, f"its Ray task failed: {first_line(str(e))}")
            for outcome in got:
                outcomes.append(outcome)
                report(describe_outcome(outcome))
    except KeyboardInterrupt:
        for ref in pending:
            ray.cancel(ref)  # a KeyboardInterrupt in the task: it writes its status and stops
        outcomes.extend(Outcome(run_name(c), "interrupted") for unit in pending.values() for c in unit)
        report("stopping: rerun the same command to continue")
    return outcomes


class RayRunner:
    """Each unit one Ray task; the connection is made (and shut down) by the sweep."""

    def __init__(self, ray: Any, cpus_per_run: int, gpus_per_run: float) -> None:
        self.ray, self.cpus, self.gpus = ray, cpus_per_run, gpus_per_run

    def train(self, units: Sequence[list[Config]], sweep_id: str, report: Callable[[str], None]) -> list[Outcome]:
        return _run_ray(self.ray, units, sweep_id, self.cpus, self.gpus, report)
