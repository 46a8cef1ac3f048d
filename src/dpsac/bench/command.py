"""Throughput, side by side: dpsac's SAC, DP-SAC and TD3 against Stable-Baselines3 and SBX, in one invocation.

    dpsac bench                                  # HalfCheetah-v5, 2 threads, all libraries installed
    dpsac bench --threads 1 --steps 2000
    dpsac bench --only update                    # the update-only microbenchmark and its FLOP floor
    dpsac bench --only e2e --rounds 3            # each ratio's median and range over 3 rounds
    dpsac bench --only update --rounds 3

End to end: every library trains the same task with the same settings (256x256 MLPs, batch 256, one
update per environment step, Adam 3e-4) in its own fresh process, one after the other, never two at once.
Each starts learning after ``--warmup`` random steps; the speed is measured over ``--steps`` steps after
that, leaving out the first ``--skip`` learning steps (the compile). With ``--rounds N`` every library trains
N times, in turn, and each ratio is taken within a round and given as its median and range over the rounds: on
a shared host a library's speed can move between invocations (docs/speed.md, "A shared host").
Stable-Baselines3 and SBX come from the optional extra ``pip install 'dpsac[bench]'`` (PyTorch as
``torch==2.13.0``, its CPU build).

Update only: one jitted update on a fixed minibatch, in ms, next to its floor: the update's FLOPs as XLA
counts them for these shapes, divided by this machine's measured float32 matmul peak.

Population: DP-SAC trained as populations of ``--population`` sizes (``dpsac train --seeds``), each in one
process: steps/s per seed and together, and the peak resident memory, whose increments show the cost of
each added seed. Sweep (CPU): two runs as a local ``dpsac sweep``, one per core with one thread each,
against one run alone with one thread: the aggregate should be close to twice the one-core rate.

    dpsac bench --device cuda --only population --population 1 20     # on a GPU machine
"""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Callable

from dpsac.bench.end_to_end import OURS, THEIRS, measure_end_to_end
from dpsac.bench.harness import BATCH, HIDDEN
from dpsac.bench.population import measure_population, measure_sweep
from dpsac.bench.update import measure_update
from dpsac.bench.worker import work


def run(ns: argparse.Namespace) -> int:
    from dpsac.envs import make_env

    env_id, threads, device, only = ns.env, ns.threads, ns.device, ns.only
    make_env(env_id)[0].close()  # a task dpsac cannot train is refused here, once, not by each worker in turn
    print(
        f"dpsac bench: {env_id}, {threads} thread(s), device {device}, MLP {HIDDEN}, batch {BATCH}, 1 update/step; "
        f"{ns.steps} steps ({ns.pop_steps} for populations and the sweep) measured after {ns.warmup} warm-up steps, "
        f"the first {ns.skip} learning steps left out"
    )
    if only in (None, "memory"):
        from dpsac.buffer import ReplayBuffer

        # np.zeros maps pages lazily, so this measures the buffer's size without touching 1 GB
        ant = ReplayBuffer(1_000_000, 105, 8, seed=0)
        print(
            f"\nmemory: a 1M-transition replay buffer for Ant-v5 (105-dim observations, 8-dim actions), "
            f"float32: {ant.nbytes / 2**30:.2f} GiB"
        )
    if only in (None, "update"):
        measure_update(ns)
    if only in (None, "e2e"):
        measure_end_to_end(ns)
    if only in (None, "population"):
        measure_population(ns)
    if only in (None, "sweep") and device == "cpu":
        measure_sweep(ns)
    return 0


def _at_least(minimum: int) -> Callable[[str], int]:
    """An argparse type: an integer >= ``minimum``, else an error naming the value."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            value = minimum - 1
        if value < minimum:
            raise argparse.ArgumentTypeError(f"{text!r} is invalid: must be an integer >= {minimum}")
        return value

    return parse


def add_arguments(ap: argparse.ArgumentParser) -> None:
    ap.add_argument("--env", default="HalfCheetah-v5", help="task (default: HalfCheetah-v5)")
    ap.add_argument(
        "--threads",
        type=_at_least(1),
        default=min(2, os.cpu_count() or 1),
        help="CPU threads of every library (default: 2, or the cores there are)",
    )
    ap.add_argument("--device", choices=["cpu", "cuda"], default="cpu", help="where dpsac's JAX runs (default: cpu)")
    ap.add_argument("--warmup", type=_at_least(0), default=1_000, help="random steps before learning (default: 1000)")
    ap.add_argument(
        "--steps", type=_at_least(1), default=3_000, help="steps measured after the warm-up (default: 3000)"
    )
    ap.add_argument("--skip", type=_at_least(0), default=500, help="first learning steps left out (default: 500)")
    ap.add_argument(
        "--only",
        choices=["memory", "update", "e2e", "population", "sweep"],
        default=None,
        help="one part of the benchmark only (sweep: CPU only)",
    )
    ap.add_argument(
        "--libs",
        nargs="+",
        default=[*OURS, *THEIRS],
        choices=[*OURS, *THEIRS],
        metavar="NAME",
        help=f"what to train end to end (default: all of {', '.join([*OURS, *THEIRS])})",
    )
    ap.add_argument(
        "--rounds",
        type=_at_least(1),
        default=1,
        help="end to end and update only: measure every library this many times, in turn, and give each ratio's "
        "median and range over the rounds (default: 1)",
    )
    ap.add_argument(
        "--population",
        type=_at_least(1),
        nargs="+",
        default=[1, 2, 4],
        metavar="N",
        help="population sizes to train (default: 1 2 4)",
    )
    ap.add_argument(
        "--env-processes",
        action="store_true",
        help="dpsac's runs step each seed's task in a process of its own (dpsac train --env-processes)",
    )
    ap.add_argument(
        "--pop-steps",
        type=_at_least(1),
        default=1_500,
        help="steps measured after the warm-up for populations and the sweep (default: 1500)",
    )


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    if argv and argv[0] == "--worker":
        return work(argv[1:])
    ap = argparse.ArgumentParser(
        prog="dpsac bench", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    add_arguments(ap)
    return run(ap.parse_args(argv))
