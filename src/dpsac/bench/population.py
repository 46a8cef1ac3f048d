"""``dpsac bench --only population`` and ``--only sweep``: how dpsac's speed scales with seeds, as DP-SAC
populations of growing size in one process (speed per seed and together, memory per seed), and as a local
``dpsac sweep`` of one run per core against one run alone on one core."""

from __future__ import annotations

import argparse
import tempfile
from typing import Any

from dpsac.bench.end_to_end import ours
from dpsac.bench.harness import BATCH, HIDDEN
from dpsac.bench.process import run_worker
from dpsac.device import usable_cores


def worker_sweep(algo: str, env_id: str, warmup: int, steps: int, skip: int, runs: int) -> dict[str, Any]:
    """``runs`` seeds as a local ``dpsac sweep``: one process per core, each pinned there with 1 thread."""
    from dpsac import sweep
    from dpsac.runs import read_csv, run_dir_for

    with tempfile.TemporaryDirectory(prefix="dpsac-bench-") as out:
        overrides = {
            "total_steps": warmup + steps,
            "exploration_steps": warmup,
            "eval_every": warmup + steps,
            "eval_episodes": 1,
            "log_every": 250,
            "checkpoint_every": 10**9,
            "buffer_size": warmup + steps,
            "hidden": HIDDEN,
            "batch_size": BATCH,
            "device": "cpu",
        }
        p = sweep.plan(out=out, algos=[algo], envs=[env_id], seeds=list(range(runs)), overrides=overrides)
        result = sweep.run(p, workers=runs, report=lambda line: None)
        if result.exit_code != 0:
            raise RuntimeError(result.summary())
        # the runs overlap in time only while all of them train: measure each over the same step window
        rates = []
        for cfg in p.configs:
            rows = [r for r in read_csv(run_dir_for(out, cfg) / "progress.csv") if int(r["step"]) >= warmup + skip]
            first, last = rows[0], rows[-1]
            rates.append(
                (int(last["step"]) - int(first["step"])) / (float(last["wall_time"]) - float(first["wall_time"]))
            )
    return {"sps": rates, "aggregate_sps": sum(rates)}


def measure_population(ns: argparse.Namespace) -> None:
    """DP-SAC populations of growing size in one process: aggregate speed, and memory per seed."""
    where = ", each task in its own process" if ns.env_processes else ""
    print(f"\npopulation: DP-SAC, N seeds in one process, networks stacked{where} ({ns.pop_steps} steps measured)")
    rows = []
    for n in ns.population:
        r = ours(ns, "dpsac", ns.threads, seeds=n, steps=ns.pop_steps)
        if isinstance(r, str):
            print(f"  {n:3d} seeds  {r}")
            continue
        rows.append((n, r))
        print(
            f"  {n:3d} seeds  {r['sps']:8.1f} steps/s per seed   {r['aggregate_sps']:9.1f} steps/s together"
            f"   JAX arrays {r['jax_mib']:6.1f} MiB ({r['jax_mib'] / n:.2f} per seed)"
            f"   process RSS {r['rss_mib']:5.0f} MiB",
            flush=True,
        )
    if rows:
        # what grows with the seeds: each seed's networks, optimisers and targets (the JAX arrays above) and
        # its replay buffer; the process's RSS is mostly JAX's runtime and compiled code, shared by all
        print(
            f"  memory per seed: {rows[0][1]['jax_mib'] / rows[0][0]:.1f} MiB of JAX arrays, plus its replay buffer "
            f"({rows[0][1]['buffer_mib_per_1m']:.0f} MiB per 1M transitions of {ns.env}, allocated as it fills)"
        )


def measure_sweep(ns: argparse.Namespace) -> None:
    """A 2-run local sweep on 2 cores against one run alone on one core with one thread."""
    cores = len(usable_cores())
    n = min(2, cores)
    print(f"\nsweep: {n} DP-SAC runs as `dpsac sweep` (one per core, 1 thread each) against one run on 1 core")
    alone = ours(ns, "dpsac", 1, steps=ns.pop_steps, core=0)  # on one core, as each sweep run is
    # the sweep's own process keeps all n cores (threads=n confines nothing): it pins each run to one of them,
    # and one thread would have confined it, and so both runs, to the first core
    together = run_worker(["sweep", "dpsac", ns.env, str(ns.warmup), str(ns.pop_steps), str(ns.skip), str(n)], n, "cpu")
    if isinstance(alone, str) or isinstance(together, str):
        print(f"  {alone if isinstance(alone, str) else together}")
        return
    rates = ", ".join(f"{r:.1f}" for r in together["sps"])
    print(f"  one run, 1 core:     {alone['sps']:8.1f} steps/s")
    print(f"  {n}-run sweep:         {together['aggregate_sps']:8.1f} steps/s together ({rates})")
    print(f"  aggregate / ({n} x one-core rate): {together['aggregate_sps'] / (n * alone['sps']):.2f}")
