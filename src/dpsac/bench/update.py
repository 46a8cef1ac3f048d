"""``dpsac bench --only update``: one jitted update on a fixed minibatch, in ms, each algorithm in a fresh process,
next to its floors measured in that process: the update's FLOPs as XLA counts them for these shapes, at the
measured rate of a 1024x1024 matmul and at that of the update's own layer shape."""

from __future__ import annotations

import argparse
from typing import Any

from dpsac.bench.end_to_end import OURS, split
from dpsac.bench.harness import HIDDEN, matmul_peak, median_range, time_update, update_fixture, update_flops
from dpsac.bench.process import run_worker


def worker_update(algo: str, env_id: str, iters: int, matmul: str = "float32") -> dict[str, Any]:
    import jax

    agent, state, batch = update_fixture(algo, env_id, matmul)
    compiled = jax.jit(agent.update, donate_argnums=0).lower(state, batch).compile()
    ms, _ = time_update(compiled, state, batch, iters, rounds=5)
    # the update's own layers are [256, 256] matmuls: XLA's rate there is the floor these shapes can reach
    return {
        "ms": ms,
        "flops": update_flops(compiled),
        "peak_gflops": matmul_peak(dtype=matmul),
        "layer_gflops": matmul_peak(HIDDEN[0], 1_000, matmul),
    }


def measure_update(ns: argparse.Namespace) -> None:
    """Each algorithm's update timed alone in a fresh process, against its floors measured in that process; with
    ``ns.rounds`` > 1, once a round in turn, each figure then summarised by its median and range over the rounds."""
    rounds: int = ns.rounds
    how = f"; {rounds} rounds, every algorithm once a round, in turn" if rounds > 1 else ""
    print(
        "\nupdate only (ms per update, the best of 5 rounds in one process; floor = XLA's FLOP count / the measured "
        f"peak of a 1024x1024 matmul; 'at layer rate': the same FLOPs at the measured rate of {HIDDEN[0]}x{HIDDEN[0]} "
        f"matmuls chained in one program{how})"
    )
    seen: dict[str, list[tuple[float, float, float]]] = {}  # per algorithm: (ms, x the floor, x the layer rate)
    for k in range(rounds):
        at = f"round {k + 1}: " if rounds > 1 else ""
        for name in (n for n in OURS if n in ns.libs):
            algo, matmul, where = split(name)
            if where == "device":
                continue  # the update alone does not touch the buffer
            r = run_worker(["update", algo, ns.env, "300", matmul], ns.threads, ns.device)
            if isinstance(r, str):
                print(f"  {at}{name:10s} {r}")
                continue
            floor = r["flops"] / (r["peak_gflops"] * 1e9) * 1e3
            layer_ms = r["flops"] / (r["layer_gflops"] * 1e9) * 1e3
            seen.setdefault(name, []).append((r["ms"], r["ms"] / floor, r["ms"] / layer_ms))
            print(
                f"  {at}{name:10s} {r['ms']:7.2f} ms   {r['flops'] / 1e9:.3f} GFLOP   peak {r['peak_gflops']:.0f} "
                f"GFLOP/s   floor {floor:.2f} ms   {r['ms'] / floor:.2f}x the floor   at layer rate "
                f"({r['layer_gflops']:.0f} GFLOP/s) {layer_ms:.2f} ms, {r['ms'] / layer_ms:.2f}x",
                flush=True,
            )
    if rounds > 1 and seen:
        print(f"\nupdate only over the {rounds} rounds: median (min-max)")
        for name, rows in seen.items():
            ms, x_floor, x_layer = ([row[i] for row in rows] for i in range(3))
            print(
                f"  {name:10s} {median_range(ms, 2)} ms   {median_range(x_floor, 2, 'x')} the floor   "
                f"{median_range(x_layer, 2, 'x')} the layer-rate floor"
            )
