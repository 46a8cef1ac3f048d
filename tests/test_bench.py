"""The measuring helpers of ``dpsac bench`` and the update benchmarks: what they time and count."""

from __future__ import annotations

import math
from typing import Any

import jax
import jax.numpy as jnp
import pytest

from dpsac import bench
from dpsac.bench import end_to_end, matmul_peak, random_batch, time_update, update, update_flops


def test_time_update_runs_warmup_then_rounds_and_keeps_the_state() -> None:
    calls: list[int] = []

    def update(state: Any, batch: Any) -> tuple[Any, dict[str, Any]]:
        calls.append(state)
        return state + 1, {}

    ms, state = time_update(update, 0, {}, iters=12, warmup=3, rounds=4)
    # 3 left out, then 4 rounds of 3: every call threads the state on
    assert calls == list(range(15)) and state == 15
    assert ms > 0 and math.isfinite(ms)


def test_the_layer_rate_is_a_chain_of_real_matmuls() -> None:
    # a chain of 200 64x64 products in one program, in both input types: a rate no CPU of a few cores exceeds
    # (a chain XLA had folded away would report one far above it)
    for dtype in ("float32", "bfloat16"):
        gflops = matmul_peak(64, reps=200, dtype=dtype, rounds=2)
        assert 0 < gflops < 5e3, (dtype, gflops)


def test_update_flops_counts_a_matmul() -> None:
    f = jax.jit(lambda a, b: a @ b).lower(jnp.ones((32, 48)), jnp.ones((48, 16))).compile()
    assert update_flops(f) == pytest.approx(2 * 32 * 48 * 16, rel=0.01)


def test_random_batch_has_the_shapes_of_a_minibatch() -> None:
    b = random_batch(5, 2, 7)
    assert {k: v.shape for k, v in b.items()} == {
        "obs": (7, 5),
        "act": (7, 2),
        "rew": (7,),
        "next_obs": (7, 5),
        "terminated": (7,),
    }
    assert float(jnp.abs(b["act"]).max()) <= 1.0 and float(b["terminated"].sum()) == 0.0


def test_rounds_take_each_ratio_within_its_round(monkeypatch: pytest.MonkeyPatch, capsys: Any) -> None:
    # the ratio of each round's pair, not the ratio of the medians (120 / 50 = 2.4 here): a host that slows
    # down between rounds weighs on both sides of a ratio alike; a failed measurement leaves its round out
    ours = iter([100.0, 150.0, 120.0])
    theirs = iter([50.0, "failed: killed", 100.0])
    monkeypatch.setattr(end_to_end, "ours", lambda *a, **k: {"sps": next(ours)})
    monkeypatch.setattr(
        end_to_end, "run_worker", lambda *a, **k: (lambda v: v if isinstance(v, str) else {"sps": v})(next(theirs))
    )
    monkeypatch.setattr(end_to_end, "installed", lambda lib: True)
    bench.main(["--only", "e2e", "--libs", "sac", "sb3-sac", "--rounds", "3"])
    out = capsys.readouterr().out
    assert "round 2: sb3 sac" in out and "failed: killed" in out
    assert "dpsac sac        120.0 (100.0-150.0)\n" in out
    assert "sb3 sac          75.0 (50.0-100.0) (2 of 3 rounds)\n" in out
    # rounds 1 and 3: 100 / 50 and 120 / 100
    assert "dpsac sac        / sb3-sac   1.60x (1.20-2.00)\n" in out


def test_update_rounds_summarise_each_process_against_its_own_floor(
    monkeypatch: pytest.MonkeyPatch, capsys: Any
) -> None:
    # each round's process measures its update and its floors together: a slow round is slow in both, and the
    # summary is the median over rounds of each process's own ratio
    results = iter(
        [
            {"ms": 5.0, "flops": 4e8, "peak_gflops": 200.0, "layer_gflops": 100.0},  # floor 2 ms, layer rate 4 ms
            {"ms": 7.0, "flops": 4e8, "peak_gflops": 100.0, "layer_gflops": 80.0},  # 4 ms, 5 ms
            "failed: killed",
        ]
    )
    monkeypatch.setattr(update, "run_worker", lambda *a, **k: next(results))
    bench.main(["--only", "update", "--libs", "sac", "--rounds", "3"])
    out = capsys.readouterr().out
    assert "round 3: sac        failed: killed" in out
    # ms 5 and 7; x the floor 2.5 and 1.75; x the layer rate 1.25 and 1.4
    assert (
        "sac        6.00 (5.00-7.00) ms   2.12x (1.75-2.50) the floor   1.32x (1.25-1.40) the layer-rate floor" in out
    )
