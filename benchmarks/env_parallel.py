"""A population's environment steps, side by side in one invocation: one after another in the trainer's thread
(dpsac's way), on a thread pool (pays where MuJoCo's step releases the GIL), and in worker processes
(Gymnasium's AsyncVectorEnv, one process per task).

    python benchmarks/env_parallel.py [--envs Hopper-v5 HalfCheetah-v5 Ant-v5] [--seeds 2 4] [--steps 3000]

Prints, per task and population size, microseconds per population step of each way and its ratio to the
serial one; the ways interleave round after round (best of --rounds), so that a noisy neighbour weighs on all
of them alike. The actions are random; the learner's update, which runs between two population steps in
training, is left out, so this is the most any parallel stepping could save.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor

import gymnasium as gym
import numpy as np


def serial(env_id: str, n: int) -> tuple[Callable[[np.ndarray], None], Callable[[], None]]:
    envs = [gym.make(env_id) for _ in range(n)]
    for i, e in enumerate(envs):
        e.reset(seed=i)

    def one(i: int, a: np.ndarray) -> None:
        _, _, terminated, truncated, _ = envs[i].step(a)
        if terminated or truncated:
            envs[i].reset()

    def step(acts: np.ndarray) -> None:
        for i in range(n):
            one(i, acts[i])

    def close() -> None:
        for e in envs:
            e.close()

    return step, close


def threads(env_id: str, n: int) -> tuple[Callable[[np.ndarray], None], Callable[[], None]]:
    envs = [gym.make(env_id) for _ in range(n)]
    for i, e in enumerate(envs):
        e.reset(seed=i)
    pool = ThreadPoolExecutor(n - 1)

    def one(i: int, a: np.ndarray) -> None:
        _, _, terminated, truncated, _ = envs[i].step(a)
        if terminated or truncated:
            envs[i].reset()

    def step(acts: np.ndarray) -> None:
        # the trainer's own thread steps the first task while the pool steps the others
        futures = [pool.submit(one, i, acts[i]) for i in range(1, n)]
        one(0, acts[0])
        for f in futures:
            f.result()

    def close() -> None:
        pool.shutdown()
        for e in envs:
            e.close()

    return step, close


def processes(env_id: str, n: int) -> tuple[Callable[[np.ndarray], None], Callable[[], None]]:
    vec = gym.vector.AsyncVectorEnv([lambda: gym.make(env_id) for _ in range(n)], shared_memory=True)
    vec.reset(seed=list(range(n)))

    def step(acts: np.ndarray) -> None:
        vec.step(acts)  # resets where an episode ended, in the worker

    return step, vec.close


WAYS = {"serial": serial, "threads": threads, "processes": processes}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--envs", nargs="+", default=["Hopper-v5", "HalfCheetah-v5", "Ant-v5"])
    p.add_argument("--seeds", nargs="+", type=int, default=[2, 4], help="population sizes")
    p.add_argument("--steps", type=int, default=3000, help="population steps per measurement")
    p.add_argument("--rounds", type=int, default=3)
    args = p.parse_args()
    if min(args.seeds) < 2:
        p.error(f"--seeds {args.seeds} is invalid: a population to step in parallel has 2 or more seeds")
    print(f"{'task':<16} {'seeds':>5} " + " ".join(f"{w + ' us':>14}" for w in WAYS) + "  (ratio to serial)")
    for env_id in args.envs:
        shape = gym.make(env_id).action_space.shape
        assert shape is not None, f"{env_id} has no continuous action space"
        act_dim = shape[0]
        for n in args.seeds:
            acts = np.random.default_rng(0).uniform(-1, 1, (args.steps, n, act_dim)).astype(np.float32)
            made = {w: f(env_id, n) for w, f in WAYS.items()}
            best = dict.fromkeys(WAYS, float("inf"))
            for _ in range(args.rounds):
                for w, (step, _) in made.items():
                    t = time.perf_counter()
                    for a in acts:
                        step(a)
                    best[w] = min(best[w], (time.perf_counter() - t) / args.steps * 1e6)
            for _, close in made.values():
                close()
            cells = " ".join(f"{best[w]:>8.0f} ({best[w] / best['serial']:.2f})" for w in WAYS)
            print(f"{env_id:<16} {n:>5} {cells}", flush=True)


if __name__ == "__main__":
    main()
