"""What every update benchmark shares: the settings, the update fixture, the timing and counting helpers, the
matmul peak its floor divides by, and the median-and-range every summary prints.

Imports no JAX at module level: a benchmark's worker sets XLA's threads before JAX starts.
"""

from __future__ import annotations

import statistics
import time
from typing import Any, cast

from dpsac.config import Algo, MatmulDtype

HIDDEN = (256, 256)
BATCH = 256


def update_fixture(algo: str, env_id: str, matmul: str = "float32") -> tuple[Any, Any, dict[str, Any]]:
    """What every update benchmark times: the agent at the benchmark's settings (MLP ``HIDDEN``, batch ``BATCH``)
    for ``env_id``'s spaces, its initial state (key 0) and a fixed minibatch (``random_batch``)."""
    import jax

    from dpsac.agents import make_agent, resolve
    from dpsac.config import Config
    from dpsac.envs import make_env

    cfg = resolve(
        Config(
            algo=cast(Algo, algo),
            env=env_id,
            hidden=HIDDEN,
            batch_size=BATCH,
            matmul_dtype=cast(MatmulDtype, matmul),
        )
    )
    _, spaces = make_env(env_id)
    agent = make_agent(cfg, spaces)
    return agent, agent.init(jax.random.PRNGKey(0)), random_batch(spaces.obs_dim, spaces.act_dim, BATCH)


def time_update(
    update: Any, state: Any, batch: dict[str, Any], iters: int, warmup: int = 20, rounds: int = 1
) -> tuple[float, Any]:
    """Milliseconds per call of a jitted ``update(state, batch) -> (state, metrics)`` (its state donated), after
    ``warmup`` calls left out: the fastest of ``rounds`` rounds of ``iters // rounds`` calls (on a shared host
    the best round is the figure that repeats); and the state it ends with."""
    import jax

    for _ in range(warmup):
        state, _m = update(state, batch)
    jax.block_until_ready(state)
    per_round = max(iters // rounds, 1)
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        for _ in range(per_round):
            state, _m = update(state, batch)
        jax.block_until_ready(state)
        best = min(best, (time.perf_counter() - t) / per_round * 1e3)
    return best, state


def update_flops(compiled: Any) -> float:
    """XLA's FLOP count of a compiled update (NaN where the backend gives none)."""
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    return float((cost or {}).get("flops", float("nan")))


def random_batch(obs_dim: int, act_dim: int, batch_size: int) -> dict[str, Any]:
    """A fixed minibatch (seed 0, nothing terminated) for timing the update alone."""
    import jax.numpy as jnp
    import numpy as np

    rng = np.random.default_rng(0)
    return {
        "obs": jnp.asarray(rng.normal(size=(batch_size, obs_dim)), jnp.float32),
        "act": jnp.asarray(rng.uniform(-1, 1, (batch_size, act_dim)), jnp.float32),
        "rew": jnp.asarray(rng.normal(size=batch_size), jnp.float32),
        "next_obs": jnp.asarray(rng.normal(size=(batch_size, obs_dim)), jnp.float32),
        "terminated": jnp.zeros(batch_size, jnp.float32),
    }


def matmul_peak(n: int = 1024, reps: int = 30, dtype: str = "float32", rounds: int = 5) -> float:
    """GFLOP/s of [n, n] @ [n, n] matmuls at these thread settings (1024: the practical peak; 256: the rate the
    update's layers can reach), the fastest of ``rounds`` calls of one program that chains ``reps`` of them, as
    an update chains its layers: no dispatch between them, which a loop of separate calls would count (a tenth
    of a 256x256 matmul's time). bfloat16: bfloat16 inputs accumulated in float32, as ``--matmul-dtype
    bfloat16`` multiplies (the cast of each input is in the time, as it is in the update)."""
    import jax
    import jax.numpy as jnp

    dt = jnp.bfloat16 if dtype == "bfloat16" else jnp.float32

    def chain(x: Any, w: Any) -> Any:  # x @ I, reps times: each product depends on the last, so none is skipped
        return jax.lax.fori_loop(0, reps, lambda _, y: jnp.dot(y.astype(dt), w, preferred_element_type=jnp.float32), x)

    f = jax.jit(chain)
    x, w = jnp.ones((n, n), jnp.float32), jnp.eye(n, dtype=dt)
    jax.block_until_ready(f(x, w))
    best = float("inf")
    for _ in range(rounds):
        t = time.perf_counter()
        jax.block_until_ready(f(x, w))
        best = min(best, time.perf_counter() - t)
    return 2 * n**3 * reps / best / 1e9


def median_range(values: list[float], digits: int, unit: str = "") -> str:
    """One value as it is; several as 'median (min-max)'."""
    text = f"{statistics.median(values):.{digits}f}{unit}"
    return text if len(values) == 1 else f"{text} ({min(values):.{digits}f}-{max(values):.{digits}f})"
