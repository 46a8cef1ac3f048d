"""Where the update's time goes: XLA's own per-operation timings (``jax.profiler``) of one jitted update, summed by
kind of operation, beside the update's wall time and its matmul floor.

    python benchmarks/profile_update.py [--algos sac dpsac td3] [--env HalfCheetah-v5] [--threads 2] [--hlo DIR]

For each algorithm, in a fresh process (XLA's thread settings take effect only before JAX starts): the update
compiled as the trainer compiles it (256x256, batch 256, the state donated), run --iters times under the
profiler. Each of XLA's CPU thunks is put in one bin, read from the optimised HLO:
  matmul      dots, alone or fused with their neighbours (XLA's and YNNPACK's dot fusions)
  rng         threefry's rounds: on the CPU JAX lowers them as a while loop of 5 iterations, one per draw
  copy        copies, transposes, concatenations and slices: fusions that only move data
  elementwise every other fusion: activations, the squashed Gaussian, the losses, Adam, the Polyak update
and the bins are printed in milliseconds of thread time per update (the thunks of one update run on several
threads at once, so they add up to more than the wall time), with each bin's share and its costliest thunks.
The floor is the update's FLOPs at the measured rate of a 256x256 matmul, as ``dpsac bench`` prints it.
"""

from __future__ import annotations

import argparse
import collections
import glob
import json
import os
import re
import subprocess
import sys
import tempfile
from typing import Any

WORKER = "--worker"
BINS = ("matmul", "rng", "copy", "elementwise")


LAYOUT = {"parameter", "copy", "bitcast", "transpose", "broadcast", "reshape", "slice", "concatenate", "tuple",
          "get-tuple-element", "constant", "dynamic-slice", "dynamic-update-slice", "pad"}  # fmt: skip


def classify(hlo: str) -> dict[str, str]:
    """Each instruction of the entry computation (XLA's thunks; a while loop's body runs inside its own) -> its bin.

    A fusion counts as a copy where its fused computation only moves data (copies, transposes, concatenations,
    slices), as elementwise where it also computes, whatever XLA named it.
    """
    computations = dict(re.findall(r"^(?:ENTRY )?%?([\w.\-]+) [^\n]*\{\n(.*?)\n\}", hlo, re.M | re.S))
    entry = hlo[hlo.index("\nENTRY ") :]
    entry = entry[: entry.index("\n}")]

    def ops(body: str) -> set[str]:
        return set(re.findall(r"= [^\n]*? ([a-z\-]+)\(", body))

    bins = {}
    for m in re.finditer(r"^\s*%?([\w.\-]+) = [^\n]*? ([a-z\-]+)\(([^\n]*)$", entry, re.M):
        name, op, rest = m.group(1), m.group(2), m.group(3)
        called = re.search(r"calls=%?([\w.\-]+)", rest)
        inner = ops(computations.get(called.group(1), "")) if called else set()
        if op == "while":
            bins[name] = "rng" if "_uniform" in rest else "elementwise"
        elif op == "dot" or "dot" in inner or "__ynn_fusion" in rest:
            bins[name] = "matmul"
        elif op in LAYOUT or (op == "fusion" and inner <= LAYOUT):
            bins[name] = "copy"
        else:
            bins[name] = "elementwise"
    return bins


def worker(algo: str, env_id: str, iters: int, threads: int, hlo_dir: str) -> dict[str, Any]:
    from dpsac.device import configure_threads

    configure_threads(threads, "cpu")
    import jax

    from dpsac.bench import HIDDEN, matmul_peak, time_update, update_fixture, update_flops

    agent, state, batch = update_fixture(algo, env_id)
    compiled = jax.jit(agent.update, donate_argnums=0).lower(state, batch).compile()
    hlo = compiled.as_text() or ""
    bins = classify(hlo)
    if hlo_dir:  # to read what a costly thunk named below computes
        with open(f"{hlo_dir}/{algo}.hlo.txt", "w") as f:
            f.write(hlo)
    # outside the profiler, which slows it
    wall_ms, state = time_update(compiled, state, batch, iters, warmup=30, rounds=5)
    with tempfile.TemporaryDirectory() as d:
        with jax.profiler.trace(d):
            for _ in range(iters):
                state, _m = compiled(state, batch)
            jax.block_until_ready(state)
        profile = jax.profiler.ProfileData.from_file(glob.glob(f"{d}/**/*.xplane.pb", recursive=True)[0])
    per_thunk: collections.Counter[str] = collections.Counter()
    for plane in profile.planes:
        for line in plane.lines:
            for ev in line.events:
                if ev.name in bins:  # XLA's thunks carry their HLO instruction's name
                    per_thunk[ev.name] += ev.duration_ns
    ms = {k: v / iters / 1e6 for k, v in per_thunk.items()}
    by_bin = dict.fromkeys(BINS, 0.0)
    for k, v in ms.items():
        by_bin[bins[k]] += v
    layer_gflops = matmul_peak(HIDDEN[0], 1_000)
    return {
        "wall_ms": wall_ms,
        "floor_ms": update_flops(compiled) / (layer_gflops * 1e9) * 1e3,
        "bins": by_bin,
        "top": {b: sorted(((v, k) for k, v in ms.items() if bins[k] == b), reverse=True)[:4] for b in BINS},
        "thunks": len(ms),
    }


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == WORKER:
        print(json.dumps(worker(sys.argv[2], sys.argv[3], int(sys.argv[4]), int(sys.argv[5]), sys.argv[6])))
        return
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algos", nargs="+", default=["sac", "dpsac", "td3"], choices=["sac", "dpsac", "td3"])
    p.add_argument("--env", default="HalfCheetah-v5")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--iters", type=int, default=300)
    p.add_argument("--hlo", default="", metavar="DIR", help="write each update's optimised HLO to DIR/ALGO.hlo.txt")
    args = p.parse_args()
    if args.hlo:
        os.makedirs(args.hlo, exist_ok=True)  # before any worker compiles, not after its first one
    for algo in args.algos:
        cmd = [
            sys.executable,
            __file__,
            WORKER,
            algo,
            args.env,
            str(args.iters),
            str(args.threads),
            os.path.abspath(args.hlo) if args.hlo else "",
        ]
        r = json.loads(subprocess.run(cmd, check=True, capture_output=True, text=True).stdout.splitlines()[-1])
        total = sum(r["bins"].values())
        print(
            f"\n{algo} on {args.env}, {args.threads} threads: {r['wall_ms']:.2f} ms per update (wall), floor "
            f"{r['floor_ms']:.2f} ms ({r['wall_ms'] / r['floor_ms']:.2f}x), {total:.2f} ms of thread time in "
            f"{r['thunks']} thunks"
        )
        for b in BINS:
            top = ", ".join(f"{k} {v:.3f}" for v, k in r["top"][b])
            print(f"  {b:<12} {r['bins'][b]:6.2f} ms  {r['bins'][b] / total:6.1%}   costliest: {top}")


if __name__ == "__main__":
    main()
