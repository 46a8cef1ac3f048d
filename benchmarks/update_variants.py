"""The update alone, side by side in one invocation: Adam per parameter leaf (dpsac's) against Adam over one
flat vector per network (optax.flatten), in float32 and with bfloat16 matmuls, for SAC, DP-SAC and TD3.

    python benchmarks/update_variants.py [--env HalfCheetah-v5] [--threads 2] [--rounds 3]

Each measurement runs in a fresh process (XLA's thread settings take effect only before JAX starts), the
variants interleaved round after round so that a noisy neighbour weighs on all of them alike; it prints each
variant's best-of-rounds milliseconds per update and its ratio to dpsac's default (leaf Adam, float32).
The losses of the two Adam forms are compared too: they must agree to float32 rounding.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys

WORKER = "--worker"


def worker(algo: str, env_id: str, flat: bool, matmul: str, iters: int) -> dict[str, float]:
    import jax
    import optax

    from dpsac.agents import make_agent
    from dpsac.bench import random_batch, time_update
    from dpsac.config import Config, resolve
    from dpsac.envs import make_env

    cfg = resolve(Config(algo=algo, env=env_id, matmul_dtype=matmul))  # type: ignore[arg-type]
    _, spaces = make_env(env_id)
    agent = make_agent(cfg, spaces)
    if flat:
        for name in ("policy_tx", "critic_tx", "alpha_tx", "actor_tx"):
            if hasattr(agent, name):
                setattr(agent, name, optax.flatten(getattr(agent, name)))
    state = agent.init(jax.random.PRNGKey(0))
    batch = random_batch(spaces.obs_dim, spaces.act_dim, cfg.batch_size)
    update = jax.jit(agent.update, donate_argnums=0)
    losses = []
    for _ in range(5):
        state, m = update(state, batch)
        losses.append(float(m["critic_loss"]))
    ms, _ = time_update(update, state, batch, iters)
    return {"ms": ms, "losses": losses}  # type: ignore[dict-item]


def main() -> int:
    if sys.argv[1:2] == [WORKER]:
        from dpsac.device import configure_threads

        algo, env_id, flat, matmul, iters, threads = sys.argv[2:8]
        configure_threads(int(threads), "cpu")
        print(json.dumps(worker(algo, env_id, flat == "1", matmul, int(iters))))
        return 0
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--env", default="HalfCheetah-v5")
    ap.add_argument("--threads", type=int, default=min(2, os.cpu_count() or 1))
    ap.add_argument("--rounds", type=int, default=3)
    ap.add_argument("--iters", type=int, default=300)
    ap.add_argument("--algos", nargs="+", default=["sac", "dpsac", "td3"])
    ns = ap.parse_args()
    variants = [("leaf", "float32"), ("flat", "float32"), ("leaf", "bfloat16"), ("flat", "bfloat16")]
    print(f"update only, {ns.env}, 256x256, batch 256, {ns.threads} thread(s), best of {ns.rounds} rounds")
    for algo in ns.algos:
        best: dict[tuple[str, str], float] = {}
        losses: dict[tuple[str, str], list[float]] = {}
        for _ in range(ns.rounds):
            for adam, matmul in variants:
                cmd = [sys.executable, __file__, WORKER, algo, ns.env, "1" if adam == "flat" else "0", matmul,
                       str(ns.iters), str(ns.threads)]  # fmt: skip
                env = {**os.environ, "JAX_PLATFORMS": "cpu"}
                out = subprocess.run(cmd, capture_output=True, text=True, env=env, check=True).stdout
                r = json.loads(out.strip().splitlines()[-1])
                best[(adam, matmul)] = min(best.get((adam, matmul), float("inf")), r["ms"])
                losses[(adam, matmul)] = r["losses"]
        base = best[("leaf", "float32")]
        for key in variants:
            print(
                f"  {algo:6s} {key[0]} Adam, {key[1]:8s} {best[key]:7.2f} ms   {base / best[key]:5.2f}x dpsac's default"
            )
        for matmul in ("float32", "bfloat16"):
            a, b = losses[("leaf", matmul)], losses[("flat", matmul)]
            gap = max(abs(x - y) / abs(x) for x, y in zip(a, b, strict=True))
            print(f"  {algo:6s} {matmul}: flat and leaf Adam's critic losses over 5 updates differ by {gap:.1e} (rel.)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
