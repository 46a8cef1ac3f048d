"""``dpsac bench --only e2e``: every library trains the same task end to end, each in its own fresh process, one
after the other; printed, each library's steps/s and each ratio of ours to theirs, taken within a round.

Also dpsac's training worker (``worker_ours``), which the population and the sweep measurements start too."""

from __future__ import annotations

import argparse
import importlib
import json
import tempfile
import time
from pathlib import Path
from typing import Any, cast

from dpsac.bench.harness import BATCH, HIDDEN, median_range
from dpsac.bench.process import run_worker
from dpsac.config import Algo, BufferDevice, Device, MatmulDtype

# -bf16: --matmul-dtype bfloat16; -devbuf: --buffer-device device
OURS = ("sac", "dpsac", "td3", "sac-bf16", "dpsac-bf16", "sac-devbuf")
THEIRS = ("sb3-sac", "sb3-td3", "sbx-sac", "sbx-td3")


def split(name: str) -> tuple[str, str, str]:
    """'sac-bf16' -> ('sac', 'bfloat16', 'auto'); 'sac-devbuf' -> ('sac', 'float32', 'device')."""
    algo, _, suffix = name.partition("-")
    return algo, "bfloat16" if suffix == "bf16" else "float32", "device" if suffix == "devbuf" else "auto"


def worker_ours(
    algo: str,
    env_id: str,
    warmup: int,
    steps: int,
    skip: int,
    seeds: int = 1,
    device: str = "cpu",
    matmul: str = "float32",
    buffer_device: str = "auto",
    env_processes: bool = False,
) -> dict[str, Any]:
    """dpsac's trainer, as ``dpsac train`` runs it; ``seeds`` > 1 trains a population in this one process."""
    from dpsac import Config
    from dpsac.runs import read_csv
    from dpsac.train import train_population

    log_every = 250
    with tempfile.TemporaryDirectory(prefix="dpsac-bench-") as out:
        cfg = Config(
            algo=cast(Algo, algo),
            env=env_id,
            total_steps=warmup + steps,
            exploration_steps=warmup,
            eval_every=warmup + steps,
            eval_episodes=1,
            log_every=log_every,
            checkpoint_every=10**9,
            buffer_size=warmup + steps,
            hidden=HIDDEN,
            batch_size=BATCH,
            device=cast(Device, device),
            matmul_dtype=cast(MatmulDtype, matmul),
            buffer_device=cast(BufferDevice, buffer_device),
            env_processes=env_processes,
            out=out,
        )
        live: list[int] = []

        def measure(row: dict[str, Any]) -> None:  # at the last evaluation, while the trainer holds its state
            import jax

            live.append(sum(a.nbytes for a in jax.live_arrays()))

        run_dir = train_population(cfg, list(range(seeds)), progress=False, callbacks=[measure])[0]
        rows = [r for r in read_csv(run_dir / "progress.csv") if int(r["step"]) >= warmup + skip]
        status = json.loads((run_dir / "status.json").read_text())
        # a seed's whole state (networks, optimisers, temperature, keys, its buffer's contents), as checkpointed
        state_mib = (run_dir / "checkpoint" / "state.safetensors").stat().st_size / 2**20
    if len(rows) < 2:
        raise ValueError(f"{steps} steps leave fewer than 2 progress rows after the skip: measure more steps")
    # wall_time is training time: acting, stepping, storing, updating, logging; not the compile or evaluation
    first, last = rows[0], rows[-1]
    sps = (int(last["step"]) - int(first["step"])) / (float(last["wall_time"]) - float(first["wall_time"]))
    return {
        "sps": sps,
        "aggregate_sps": sps * seeds,
        "compile_s": status["compile_s"],
        "rss_mib": _rss_mib(),
        "state_mib": state_mib,
        # the networks, optimisers and targets of all seeds (called once per seed: the last call holds all)
        "jax_mib": live[-1] / 2**20,
        "buffer_mib_per_1m": 1_000_000 * _transition_bytes(env_id) / 2**20,
    }


def _transition_bytes(env_id: str) -> int:
    from dpsac.envs import make_env

    env, sp = make_env(env_id)
    env.close()
    return 4 * (2 * sp.obs_dim + sp.act_dim + 2)  # float32 obs, next_obs, act, reward, terminated


def _rss_mib() -> float:
    """This process's resident memory now (Linux), after training: what the run holds, not a compile's peak."""
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def worker_theirs(lib: str, algo: str, env_id: str, warmup: int, steps: int, skip: int, threads: int) -> dict[str, Any]:
    import gymnasium as gym
    import numpy as np
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.logger import Logger
    from stable_baselines3.common.noise import NormalActionNoise

    # the [bench] extra's libraries, by name: the project type-checks without them installed
    algos = importlib.import_module("stable_baselines3" if lib == "sb3" else "sbx")
    extra: dict[str, Any] = {}
    if lib == "sb3":
        importlib.import_module("torch").set_num_threads(threads)
        extra["device"] = "cpu"
    marks: dict[str, float] = {}

    class Clock(BaseCallback):
        def _on_step(self) -> bool:
            if self.num_timesteps == warmup + skip:
                marks["start"] = time.perf_counter()
            return True

    env = gym.make(env_id)
    common = dict(
        learning_starts=warmup,
        batch_size=BATCH,
        buffer_size=warmup + steps,
        learning_rate=3e-4,
        policy_kwargs={"net_arch": list(HIDDEN)},
        train_freq=1,
        gradient_steps=1,
        seed=0,
        verbose=0,
        **extra,
    )
    if algo == "sac":
        model = algos.SAC("MlpPolicy", env, **common)
    else:
        act_dim = int(np.prod(env.action_space.shape or (1,)))
        noise = NormalActionNoise(np.zeros(act_dim), 0.1 * np.ones(act_dim))  # TD3's paper; SB3 has none by default
        model = algos.TD3("MlpPolicy", env, action_noise=noise, **common)
    model.set_logger(Logger(folder=None, output_formats=[]))  # else each run leaves an empty folder in the temp dir
    model.learn(total_timesteps=warmup + steps, callback=Clock())
    return {"sps": (steps - skip) / (time.perf_counter() - marks["start"])}


def installed(lib: str) -> bool:
    import importlib.util

    return importlib.util.find_spec({"sb3": "stable_baselines3", "sbx": "sbx"}[lib]) is not None


def ours(
    ns: argparse.Namespace,
    algo: str,
    threads: int,
    seeds: int = 1,
    steps: int | None = None,
    core: int | None = None,
) -> dict[str, Any] | str:
    """``worker_ours`` in a fresh process, at ``ns``'s settings."""
    name, matmul, where = split(algo)
    args = [
        name,
        ns.env,
        str(ns.warmup),
        str(ns.steps if steps is None else steps),
        str(ns.skip),
        str(seeds),
        ns.device,
        matmul,
        where,
        str(int(ns.env_processes)),
    ]
    return run_worker(["ours", *args], threads, ns.device, core)


def measure_end_to_end(ns: argparse.Namespace) -> None:
    """Every library once a round, in turn, for ``ns.rounds`` rounds: each ratio is taken within a round (the two
    measured minutes apart, not an invocation apart), then summarised over the rounds by its median and range."""
    rounds: int = ns.rounds
    many = rounds > 1
    how = f"; {rounds} rounds, every library once a round, in turn" if many else ""
    print(f"\nend to end (environment steps per second{how})")
    sps: dict[str, list[float | None]] = {}  # per library, a value per round it ran (None: it failed)
    for k in range(rounds):
        for name in ns.libs:
            if name in OURS:
                label = f"dpsac {name}"
                r = ours(ns, name, ns.threads)
            else:
                lib, algo = name.split("-")
                label = f"{lib} {algo}"
                if not installed(lib):
                    if k == 0:
                        print(f"  {label:16s} not installed (pip install 'dpsac[bench]')")
                    continue
                args = [lib, algo, ns.env, str(ns.warmup), str(ns.steps), str(ns.skip), str(ns.threads)]
                r = run_worker(["theirs", *args], ns.threads, ns.device)
            at = f"round {k + 1}: " if many else ""
            if isinstance(r, str):
                print(f"  {at}{label:16s} {r}")
                sps.setdefault(name, []).append(None)
                continue
            sps.setdefault(name, []).append(r["sps"])
            print(f"  {at}{label:16s} {r['sps']:8.1f} steps/s", flush=True)
    if many:
        print(f"\nend to end over the {rounds} rounds: median (min-max) steps/s")
        for name, values in sps.items():
            seen = [v for v in values if v is not None]
            if seen:
                label = f"dpsac {name}" if name in OURS else name.replace("-", " ")
                print(
                    f"  {label:16s} {median_range(seen, 1)}"
                    + (f" ({len(seen)} of {rounds} rounds)" if len(seen) < len(values) else "")
                )
    _ratios(sps, rounds)


def _ratios(sps: dict[str, list[float | None]], rounds: int) -> None:
    """Each pair's ratio, ours / theirs, taken within each round both measured, then its median and range."""
    pairs = [(o, t) for o in OURS for t in ("sb3-sac", "sbx-sac", "sb3-td3", "sbx-td3")]
    pairs = [(o, t) for o, t in pairs if (o == "td3") == t.endswith("td3")]
    pairs += [(o, "sac") for o in ("sac-bf16", "sac-devbuf")]
    ratios = {}
    for a, b in pairs:
        both = zip(sps.get(a, []), sps.get(b, []), strict=False)
        per_round = [x / y for x, y in both if x is not None and y is not None]
        if per_round:
            ratios[a, b] = per_round
    if ratios:
        where = (
            f"each within its round, median (min-max) over the {rounds} rounds"
            if rounds > 1
            else "in this one invocation"
        )
        print(f"\nratios, ours / theirs (measured above, {where})")
        for (a, b), per_round in ratios.items():
            theirs_name = f"dpsac {b}" if b in OURS else b
            print(f"  dpsac {a:10s} / {theirs_name:9s} {median_range(per_round, 2, 'x')}")
