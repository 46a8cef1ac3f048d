"""The report on run directories written by hand: every number checked against one computed by hand."""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import subprocess
import sys
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dpsac.cli import main
from dpsac.report import ReportOptions, make_report
from dpsac.report.aggregate import probability_of_improvement, score_distribution
from dpsac.report.compare import PERMUTATIONS, compare_values, iqm, iqm_permutation_p
from dpsac.report.load import load_runs
from dpsac.report.stats import make_groups

from helpers import write_run


def write_fixture(root: Path) -> Path:
    """Hopper: SAC 3 seeds done; DP-SAC seed 0 done, seed 1 still running (shorter), seed 2 missing.
    Walker2d: SAC and DP-SAC, 2 seeds each, done at 200k."""
    k = 100_000
    write_run(root, "Hopper-v5", "sac", 0, [(k, 100.0), (2 * k, 300.0), (3 * k, 200.0)])
    write_run(root, "Hopper-v5", "sac", 1, [(k, 200.0), (2 * k, 250.0), (3 * k, 400.0)])
    write_run(root, "Hopper-v5", "sac", 2, [(k, 0.0), (2 * k, 350.0), (3 * k, 300.0)])
    write_run(root, "Hopper-v5", "dpsac", 0, [(k, 500.0), (2 * k, 600.0), (3 * k, 700.0)])
    write_run(root, "Hopper-v5", "dpsac", 1, [(k, 300.0), (2 * k, 800.0)], state="running", step=250_000)
    for label, r0, r1 in (("sac", (1000.0, 2000.0), (1500.0, 2500.0)), ("dpsac", (2000.0, 3000.0), (1000.0, 4000.0))):
        write_run(root, "Walker2d-v5", label, 0, [(k, r0[0]), (2 * k, r0[1])], total=2 * k)
        write_run(root, "Walker2d-v5", label, 1, [(k, r1[0]), (2 * k, r1[1])], total=2 * k)
    (root / "_sweep").mkdir()
    argv = ["/venv/bin/dpsac", "sweep", "--algos", "sac", "dpsac"]
    (root / "_sweep" / "events.jsonl").write_text(
        json.dumps({"time": "2026-01-01T10:00:00+0000", "event": "sweep-start", "sweep": "s1", "argv": argv})
        + "\n"
        + json.dumps({"time": "2026-01-01T10:02:30+0000", "event": "sweep-end", "sweep": "s1"})
        + "\n"
    )
    return root


@pytest.fixture
def runs_dir(tmp_path: Path) -> Path:
    return write_fixture(tmp_path / "runs")


def _group(summary: dict[str, Any], env: str, label: str) -> dict[str, Any]:
    return next(g for g in summary["groups"] if (g["env"], g["label"]) == (env, label))


def test_report_numbers_match_hand_computation(runs_dir: Path, tmp_path: Path) -> None:
    out = tmp_path / "report"
    # in a fresh interpreter, to check too that the report never imports JAX or the agents
    code = (
        "import sys\n"
        "from dpsac.report import ReportOptions, make_report\n"
        f"make_report({str(runs_dir)!r}, {str(out)!r}, ReportOptions(bootstrap_band=True, reps=50,"
        " random_scores={'Hopper-v5': 0.0, 'Walker2d': 0.0},"
        " reference_scores={'Hopper-v5': 1000.0, 'Walker2d': 4000.0}))\n"
        "bad = [m for m in sys.modules if m == 'jax' or m.startswith(('jax.', 'dpsac.agents', 'optax'))]\n"
        "assert not bad, bad\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=120)
    summary = json.loads((out / "summary.json").read_text())
    for name in ["curves.png", "curves.pdf", "table.md", "table.tex", "aggregate.md", "aggregate.png", "summary.json"]:
        assert (out / name).stat().st_size > 0, name

    sac = _group(summary, "Hopper-v5", "sac")
    assert sac["seeds"] == [0, 1, 2] and sac["complete"]
    # seed-mean curve [100, 300, 300]: its peak is at 200k (the first maximum), where seeds read 300, 250, 350
    assert sac["peak_of_mean"] == {"mean": 300.0, "sd": 50.0, "n": 3, "step": 200_000}
    # each seed's peak: 300, 400, 350
    assert sac["mean_of_peaks"] == {"mean": 350.0, "sd": 50.0, "n": 3, "step": None}
    assert sac["final"] == {"mean": 300.0, "sd": 100.0, "n": 3, "step": 300_000}  # 200, 400, 300
    assert sac["budgets"]["100000"] == {"mean": 100.0, "sd": 100.0, "n": 3, "step": 100_000}  # 100, 200, 0
    assert sac["budgets"]["300000"] == sac["final"]
    assert sac["budgets"]["1000000"] is None

    # DP-SAC on Hopper: seed 1 stopped at 200k, so both seeds are read on 100k and 200k only, never averaged
    # with seed 0 alone at 300k
    dp = _group(summary, "Hopper-v5", "dpsac")
    assert dp["seeds"] == [0, 1] and not dp["complete"]
    assert dp["curve"]["steps"] == [100_000, 200_000]
    assert dp["curve"]["mean"] == [400.0, 700.0]
    assert dp["curve"]["min"] == [300.0, 600.0] and dp["curve"]["max"] == [500.0, 800.0]
    sd = math.sqrt(2) * 100  # S.D. (n - 1) of 600 and 800
    assert dp["peak_of_mean"]["mean"] == 700.0 and dp["peak_of_mean"]["sd"] == pytest.approx(sd)
    assert dp["mean_of_peaks"]["mean"] == 700.0 and dp["mean_of_peaks"]["sd"] == pytest.approx(sd)
    assert dp["final"]["step"] == 200_000
    assert dp["budgets"]["300000"] is None
    lo, hi = dp["curve"]["ci95_low"], dp["curve"]["ci95_high"]
    assert all(lo_ <= m <= hi_ for lo_, m, hi_ in zip(lo, dp["curve"]["mean"], hi, strict=True))
    assert lo[1] >= 600.0 and hi[1] <= 800.0  # a mean of resampled seeds stays within the seeds

    walker = _group(summary, "Walker2d-v5", "sac")
    assert walker["peak_of_mean"]["mean"] == 2250.0 and walker["peak_of_mean"]["sd"] == pytest.approx(353.5534, 1e-6)

    notes = " | ".join(summary["notes"])
    assert "seed 1 is running at step 250000 of 300000" in notes
    assert "evaluation steps common to all 2 seeds (up to step 200000)" in notes
    assert "missing seed(s) 2" in notes

    # aggregate: Hopper read at 200k (the last step all its curves reached), Walker2d at 200k; SAC's seed 2
    # lacks Walker2d, so the score matrices are seeds {0, 1} x 2 tasks
    agg = summary["aggregate"]
    assert agg["tasks"] == ["Hopper-v5", "Walker2d-v5"]
    assert agg["steps"] == {"Hopper-v5": 200_000, "Walker2d-v5": 200_000}
    assert agg["normalisers"]["Hopper-v5"] == {"random": 0.0, "reference": 1000.0, "source": "given"}
    s_sac = agg["labels"]["sac"]
    assert s_sac["seeds"] == [0, 1]
    assert s_sac["scores"] == [[0.3, 0.5], [0.25, 0.625]]
    assert s_sac["Mean"]["point"] == pytest.approx(0.41875)
    assert s_sac["Median"]["point"] == pytest.approx(0.41875)  # median of 2 task means
    assert s_sac["IQM"]["point"] == pytest.approx(0.4)  # middle half of 0.25, 0.3, 0.5, 0.625
    assert s_sac["Optimality gap"]["point"] == pytest.approx(1 - 0.41875)
    s_dp = agg["labels"]["dpsac"]
    assert s_dp["scores"] == [[0.6, 0.75], [0.8, 1.0]]
    assert s_dp["IQM"]["point"] == pytest.approx(0.775)
    assert s_dp["Optimality gap"]["point"] == pytest.approx(1 - 0.7875)
    for m in ("IQM", "Median", "Mean", "Optimality gap"):
        low, high = s_dp[m]["ci95"]
        assert low <= s_dp[m]["point"] <= high
    poi = {(p["x"], p["y"]): p["p"] for p in agg["probability_of_improvement"]}
    assert poi == {("sac", "dpsac"): 0.0, ("dpsac", "sac"): 1.0}  # every DP-SAC run beats every SAC run
    assert any("seed(s) 2 left out of the aggregate" in n for n in summary["aggregate_notes"])

    table = (out / "table.md").read_text()
    assert "| task | SAC | DP-SAC |" in table  # the paper's column order
    assert "| Hopper-v5 | 300.00 ± 50.00 (n=3, @200k) | 700.00 ± 141.42 (n=2, @200k) |" in table
    assert "| Hopper-v5 | 350.00 ± 50.00 (n=3) | 700.00 ± 141.42 (n=2) |" in table
    assert "| Hopper-v5 | 100.00 ± 100.00 (n=3) | 400.00 ± 141.42 (n=2) |" in table  # at 100k
    assert "| Hopper-v5 | 300.00 ± 100.00 (n=3) | not reached |" in table  # at 300k
    assert "Return at 1M steps" not in table  # no curve got there
    assert "seed 1 is running" in table
    # how the numbers were made: from the runs' config.json and the sweep's events
    assert "Made by dpsac 0.1.0 at commit(s) `abc123`, on Some CPU, 2 cores, cpu; the runs trained for 4.5 min" in table
    assert "Sweep s1 (2.5 min wall time): `dpsac sweep --algos sac dpsac`" in table
    assert summary["provenance"]["sweeps_wall_s"] == 150.0
    tex = (out / "table.tex").read_text()
    assert r"$300.00 \pm 50.00$ ($n=3$, @200k)" in tex and r"\toprule" in tex
    aggregate_md = (out / "aggregate.md").read_text()
    assert "| SAC | 2 x 2 | 0.400 [" in aggregate_md


def test_the_aggregates_fast_statistics_are_rliables_to_the_digit() -> None:
    """The probability of improvement and the score distribution, written for speed, equal rliable's own on runs
    with ties, NaNs and equal columns, run counts 1 to 11 and 1 to 4 tasks: the one reference they keep."""
    from rliable import library, metrics

    rng = np.random.default_rng(0)
    for _ in range(100):
        n, m, tasks = int(rng.integers(1, 12)), int(rng.integers(1, 12)), int(rng.integers(1, 5))
        x = rng.integers(0, 5, (n, tasks)) / 4 if rng.random() < 0.5 else rng.normal(size=(n, tasks))
        y = rng.integers(0, 5, (m, tasks)) / 4 if rng.random() < 0.5 else rng.normal(size=(m, tasks))
        if n == m and rng.random() < 0.2:
            y[:, 0] = x[:, 0]  # a task where both are the same runs: 0.5 without a test
        if rng.random() < 0.05:
            x[0, -1] = np.nan
        want = metrics.probability_of_improvement(x, y)
        got = probability_of_improvement(x, y)
        assert got == want or (math.isnan(got) and math.isnan(want)), (x, y, got, want)
        taus = np.linspace(min(0.0, float(np.nanmin(x))), max(1.0, float(np.nanmax(x))), 101)
        np.testing.assert_array_equal(score_distribution(x, taus), library.score_distributions(x, taus))


def test_torn_and_repeated_rows_are_said_not_hidden(tmp_path: Path) -> None:
    d = write_run(tmp_path, "Hopper-v5", "td3", 0, [(1000, 1.0), (2000, 2.0)])
    with open(d / "eval.csv", "a") as f:
        f.write("2000,5.0,0.0,5.0,1000,2.0\n3000,7.")  # a repeated step, then a torn row
    (run,) = load_runs(tmp_path)
    assert run.steps.tolist() == [1000, 2000] and run.returns.tolist() == [1.0, 5.0]
    assert any("repeats step(s) [2000]" in p for p in run.problems)
    assert any("line 5 is incomplete" in p for p in run.problems)
    (group,) = make_groups([run])
    assert any("repeats step" in n for n in group.notes)


def test_failed_and_empty_runs_are_listed(tmp_path: Path) -> None:
    write_run(tmp_path, "Hopper-v5", "sac", 0, [(1000, 10.0), (2000, 20.0)], total=2000)
    d = tmp_path / "Hopper-v5" / "sac" / "seed_1"
    d.mkdir()
    (d / "error.txt").write_text("ConfigError: tau=5 is invalid\n")
    runs = load_runs(tmp_path)
    assert [r.state for r in runs] == ["done", "failed"]
    (group,) = make_groups(runs)
    assert group.seeds == (0,)
    assert any("seed 1 has no evaluation yet; left out" in n for n in group.notes)
    assert any("seed 1 is failed" in n for n in group.notes)


def test_report_bad_input_is_one_line(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "report"
    assert main(["report", str(tmp_path / "nope"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("dpsac: error: runs=") and "not a directory" in err and "\n" not in err
    write_run(tmp_path / "runs", "Hopper-v5", "sac", 0, [(1000, 1.0)])
    assert main(["report", str(tmp_path / "runs"), "--out", str(out), "--random-score", "Hopper"]) == 2
    assert "ENV=RETURN" in capsys.readouterr().err
    assert main(["report", str(tmp_path / "runs"), "--out", str(out), "--bootstrap-reps", "0"]) == 2
    assert not out.exists()
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty"), "--out", str(out)]) == 2
    assert "holds no run directories" in capsys.readouterr().err


def test_a_report_stopped_while_writing_leaves_the_last_whole_files(
    runs_dir: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Each file of a report is written beside itself and renamed over: a report stopped between the two (here,
    the rename fails) leaves the previous report's file whole, never half a summary.json or a blank figure."""
    out = tmp_path / "report"
    options = ReportOptions(reps=20, budgets=(2000,))
    make_report(runs_dir, out, options)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    assert {"summary.json", "table.md", "curves.png", "curves.pdf"} <= set(before)

    def stopped(src: object, dst: object) -> None:
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", stopped)
    with pytest.raises(KeyboardInterrupt):
        make_report(runs_dir, out, ReportOptions(reps=30, budgets=(1000, 2000)))
    monkeypatch.undo()
    assert {p.name: p.read_bytes() for p in out.iterdir() if not p.name.startswith(".")} == before
    json.loads((out / "summary.json").read_text())  # whole


def test_compare_pairs_by_hand(tmp_path: Path) -> None:
    """compare.md / summary.json: means, S.D., IQMs and the difference's interval, against numpy by hand (on a
    task without reference returns: no rliable aggregate, which --compare does not read, is bootstrapped)."""
    root = tmp_path / "runs"
    a_vals = [100.0, 200.0, 300.0, 400.0, 1000.0]  # IQM: mean of the middle three, 300
    b_vals = [110.0, 190.0, 310.0, 390.0, 500.0]
    far = [5000.0 + 10 * s for s in range(5)]  # far ahead of b: its interval excludes 0
    for seed, (a, b, f) in enumerate(zip(a_vals, b_vals, far, strict=True)):
        write_run(root, "Pendulum-v1", "sac", seed, [(50_000, a), (100_000, a)], total=100_000)
        write_run(root, "Pendulum-v1", "sb3-sac", seed, [(50_000, b), (100_000, b)], total=100_000, algo="sac")
        write_run(root, "Pendulum-v1", "far", seed, [(50_000, f)], step=50_000, total=100_000, algo="sac")
    out = tmp_path / "report"

    def report(into: Path, *pairs: str) -> int:
        args = ["--budgets", "50000", "100000", "--bootstrap-reps", "100", "--no-figures", "--compare", *pairs]
        return main(["report", str(root), "--out", str(into), *args])

    assert report(out, "sac:sb3-sac", "far:sb3-sac") == 0
    summary = json.loads((out / "summary.json").read_text())
    by = {(c["a"], c["budget"]): c for c in summary["comparisons"]}
    assert set(by) == {("sac", 50_000), ("sac", 100_000), ("far", 50_000)}  # far never reached 100k: a note says
    assert any("far:sb3-sac" in n and "100k" in n for n in summary["compare_notes"])
    c = by[("sac", 100_000)]
    assert c["a_stat"]["mean"] == pytest.approx(400.0) and c["b_stat"]["mean"] == pytest.approx(300.0)
    assert c["a_stat"]["sd"] == pytest.approx(353.5533906)
    assert c["a_iqm"]["point"] == pytest.approx(300.0) and c["b_iqm"]["point"] == pytest.approx(296.6666667)
    assert c["iqm_ratio"] == pytest.approx(300.0 / 296.6666667)
    r = c["iqm_ratio_ci"]  # a ratio of two IQMs of resamples: bounded by the extremes' ratios, around the point
    assert min(a_vals) / max(b_vals) <= r["low"] < c["iqm_ratio"] < r["high"] <= max(a_vals) / min(b_vals)
    assert c["iqm_permutation_p"] == pytest.approx(iqm_permutation_p(np.array(a_vals), np.array(b_vals), RNG))
    d = c["mean_difference"]
    assert d["point"] == pytest.approx(100.0) and d["low"] < 0 < d["high"]
    assert c["verdict"] == "no difference shown"
    # the interval is a percentile bootstrap of A's and B's seeds resampled apart: bounded by the extremes
    assert min(a_vals) - max(b_vals) <= d["low"] and d["high"] <= max(a_vals) - min(b_vals)
    f = by[("far", 50_000)]
    assert f["mean_difference"]["low"] > 0 and f["verdict"] == "far ahead"
    # each comparison draws from generators of its own: asked for after another pair, or alone, the same figures
    again = tmp_path / "again"
    assert report(again, "far:sb3-sac", "sac:sb3-sac") == 0
    moved = {(c["a"], c["budget"]): c for c in json.loads((again / "summary.json").read_text())["comparisons"]}
    assert moved == by
    text = (out / "compare.md").read_text()
    assert "| Pendulum-v1 | 100k | SAC | SB3 SAC | 400 ± 354 (n=5) | 300 ± 155 (n=5) |" in text
    assert f"| {c['iqm_ratio']:.2f} [{r['low']:.2f}, {r['high']:.2f}] |" in text
    assert "no difference shown" in text and "far ahead" in text


def test_iqm_ratio_interval_is_the_ratio_of_the_resampled_iqms() -> None:
    """The IQM ratio's interval: the 2.5% and 97.5% quantiles of IQM(A*) / IQM(B*) over the same resamples that
    give the IQMs' own intervals (A's seeds drawn first, then B's), by hand with the same generator."""
    xa, xb = (
        np.array([300.0, 340.0, 390.0, 460.0, 530.0, 630.0, 3070.0]),
        np.array([320.0, 650.0, 680.0, 990.0, 2230.0]),
    )
    c = compare_values("Hopper-v5", "a", "b", 100_000, (100_000, xa), (100_000, xb), 400, 3)
    rng = np.random.default_rng(3)
    ra, rb = xa[rng.integers(0, 7, size=(400, 7))], xb[rng.integers(0, 5, size=(400, 5))]
    lo, hi = np.quantile(iqm(ra) / iqm(rb), [0.025, 0.975])
    assert c.iqm_ratio_ci == pytest.approx((lo, hi)) and c.iqm_ratio == pytest.approx(iqm(xa) / iqm(xb))
    assert c.a_iqm[1:] == pytest.approx(tuple(np.quantile(iqm(ra), [0.025, 0.975])))  # the same resamples
    assert c.to_dict()["iqm_ratio_ci"] == {"low": c.iqm_ratio_ci[0], "high": c.iqm_ratio_ci[1]}


def test_iqm_ratio_interval_is_unbounded_not_nan_where_resamples_of_b_have_an_iqm_of_0() -> None:
    """B's seeds mostly 0: many resamples have IQM(B*) = 0, so IQM(A*) / IQM(B*) is inf in more than 2.5% of
    them; the interval's upper end is then inf (no bound shown), where interpolating between two infs gave nan."""
    xa, xb = np.array([100.0, 110.0, 120.0, 130.0]), np.array([0.0, 0.0, 0.0, 400.0])
    c = compare_values("Hopper-v5", "a", "b", 100_000, (100_000, xa), (100_000, xb), 200, 0)
    rng = np.random.default_rng(0)
    ra, rb = xa[rng.integers(0, 4, size=(200, 4))], xb[rng.integers(0, 4, size=(200, 4))]
    with np.errstate(divide="ignore"):
        ratios = iqm(ra) / iqm(rb)
    assert np.isinf(ratios).mean() > 0.025 and not np.isnan(ratios).any()  # the case this test is for
    low, high = c.iqm_ratio_ci
    assert high == math.inf and low == pytest.approx(np.quantile(ratios, 0.025))
    assert c.diff[1] < c.diff[2]  # the difference of the means is untouched: finite resamples


RNG = np.random.default_rng(0)


def test_the_iqm_permutation_p_value_counts_relabellings_by_hand() -> None:
    # 2 seeds each (the IQM of two is their mean): of the 6 ways to pick A from {1, 2, 3, 4}, the IQM
    # differences are -2, -1, 0, 0, 1, 2, so the observed |-2| is reached by 2 of them
    assert iqm_permutation_p(np.array([1.0, 2.0]), np.array([3.0, 4.0]), RNG) == pytest.approx(2 / 6)
    assert iqm_permutation_p(np.array([1.0, 3.0]), np.array([2.0, 4.0]), RNG) == pytest.approx(4 / 6)
    assert iqm_permutation_p(np.array([5.0, 5.0, 5.0]), np.array([5.0, 5.0, 5.0]), RNG) == 1.0
    # 5 against 5 apart (IQM: the middle three): of the 252 labellings only four reach the observed 12 - 2 = 10,
    # the observed one, A's lowest swapped with B's highest (which leaves both middles as they were), and
    # those two mirrored
    a, b = np.arange(10.0, 15.0), np.arange(5.0)
    assert iqm_permutation_p(a, b, RNG) == pytest.approx(4 / 252)


def test_the_iqm_permutation_p_value_is_drawn_where_relabellings_are_too_many() -> None:
    # 12 against 12: 2.7 million relabellings, so 20,000 are drawn. The same values in another order: every
    # relabelling's difference reaches the observed 0. Two groups 100 apart: only the observed labelling (and
    # its mirror, one in 1.35 million) reaches theirs, so p is the smallest a draw can give
    rng = np.random.default_rng(1)
    b = rng.normal(size=12)
    assert iqm_permutation_p(rng.permutation(b), b, RNG) == 1.0
    apart = iqm_permutation_p(rng.normal(size=12) + 100.0, b, RNG)
    assert apart == pytest.approx(1 / PERMUTATIONS)


def test_compare_window_scores_each_seed_by_the_mean_of_its_last_evaluations(tmp_path: Path) -> None:
    """--compare-window W: a seed's score at a budget is the mean of its evaluations in (budget - W, budget]."""
    root = tmp_path / "runs"
    steps = [25_000, 50_000, 75_000, 100_000]
    for seed in range(3):
        a = [10.0 * seed, 100.0 + seed, 200.0 + seed, 300.0 + seed]  # in (50k, 100k]: 250 + seed
        b = [0.0, 0.0, 400.0, 0.0]  # its 100k evaluation alone is 0; the window's mean is 200
        write_run(root, "Hopper-v5", "sac", seed, list(zip(steps, a, strict=True)), total=100_000)
        write_run(root, "Hopper-v5", "sb3-sac", seed, list(zip(steps, b, strict=True)), total=100_000, algo="sac")
    out = tmp_path / "report"
    args = ["report", str(root), "--out", str(out), "--budgets", "100000", "--no-figures", "--compare", "sac:sb3-sac"]
    assert main([*args, "--compare-window", "50000", "--bootstrap-reps", "50"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    (c,) = summary["comparisons"]
    assert c["window"] == 50_000 and summary["options"]["compare_window"] == 50_000
    assert c["a_stat"]["mean"] == pytest.approx(251.0) and c["b_stat"]["mean"] == pytest.approx(200.0)
    assert c["mean_difference"]["point"] == pytest.approx(51.0) and c["verdict"] == "SAC ahead"
    assert "mean of its evaluations in (step - 50k, step]" in (out / "compare.md").read_text()
    # the aggregate scores each run the same way: its window's mean, normalised
    agg = summary["aggregate"]
    norm = agg["normalisers"]["Hopper-v5"]
    scale = norm["reference"] - norm["random"]
    assert agg["window"] == 50_000 and "in (step - 50k, step]" in (out / "aggregate.md").read_text()
    assert [s for (s,) in agg["labels"]["sac"]["scores"]] == pytest.approx(
        [(250.0 + s - norm["random"]) / scale for s in range(3)]
    )
    assert [s for (s,) in agg["labels"]["sb3-sac"]["scores"]] == pytest.approx([(200.0 - norm["random"]) / scale] * 3)
    # without the window, the one evaluation at 100k: 301 against 0
    assert main([*args, "--bootstrap-reps", "50"]) == 0
    summary = json.loads((out / "summary.json").read_text())
    (c,) = summary["comparisons"]
    assert c["a_stat"]["mean"] == pytest.approx(301.0) and c["b_stat"]["mean"] == pytest.approx(0.0)
    assert summary["aggregate"]["window"] == 0
    assert [s for (s,) in summary["aggregate"]["labels"]["sac"]["scores"]] == pytest.approx(
        [(300.0 + s - norm["random"]) / scale for s in range(3)]
    )


def test_compare_window_must_not_be_negative(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "runs"
    write_run(root, "Hopper-v5", "sac", 0, [(5_000, 1.0)])
    assert main(["report", str(root), "--out", str(tmp_path / "r"), "--compare-window", "-5"]) == 2
    err = capsys.readouterr().err.strip()
    assert "compare_window=-5 is invalid" in err and "\n" not in err


def test_compare_refuses_a_malformed_pair(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    root = tmp_path / "runs"
    write_run(root, "Hopper-v5", "sac", 0, [(5_000, 1.0)])
    for bad in ("sac", "sac:", "sac:sac"):
        assert main(["report", str(root), "--out", str(tmp_path / "r"), "--compare", bad]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and repr(bad) in err[0] and "A:B" in err[0]
    assert not (tmp_path / "r").exists()


def bias_row(estimate: float, realised: float, entropy: float = 0.0) -> dict[str, float]:
    return {
        "bias_q_min": estimate,
        "bias_return": realised,
        "bias": estimate - realised,
        "bias_norm": (estimate - realised) / abs(realised),
        "bias_entropy": entropy,
        "bias_implied_entropy": estimate - (realised - entropy),
    }


def test_bias_diagnostic_is_reported_per_label_and_budget(tmp_path: Path) -> None:
    """bias.md, bias.png, table.md's bias sections and summary.json's bias, against the numbers by hand; a label
    without the diagnostic is left out of it, and a seed without it is said."""
    root = tmp_path / "runs"
    k = 50_000
    estimates = {"sac": [(120.0, 150.0), (140.0, 200.0), (160.0, 250.0)], "dpsac": [(100.0, 110.0), (90.0, 120.0)]}
    for label, per_seed in estimates.items():
        for seed, (e1, e2) in enumerate(per_seed):
            rows = [bias_row(e1, 100.0, 10.0), bias_row(e2, 200.0, 20.0)]
            write_run(root, "Walker2d-v5", label, seed, [(k, 1.0), (2 * k, 2.0)], total=2 * k, bias=rows)
    write_run(root, "Walker2d-v5", "dpsac", 2, [(k, 1.0), (2 * k, 2.0)], total=2 * k)  # recorded no diagnostic
    write_run(root, "Walker2d-v5", "td3", 0, [(k, 1.0), (2 * k, 2.0)], total=2 * k)
    out = tmp_path / "report"
    assert main(["report", str(root), "--out", str(out), "--budgets", "50000", "100000", "--bootstrap-reps", "50"]) == 0
    assert {"bias.md", "bias.png", "bias.pdf"} <= {p.name for p in out.iterdir()}
    summary = json.loads((out / "summary.json").read_text())
    sac = _group(summary, "Walker2d-v5", "sac")["bias"]
    at = sac["budgets"]["100000"]
    assert at["bias"]["mean"] == pytest.approx(0.0) and at["bias"]["n"] == 3  # 150, 200, 250 against 200
    assert at["bias"]["sd"] == pytest.approx(50.0)
    assert -50.0 <= at["bias"]["ci95"][0] <= 0.0 <= at["bias"]["ci95"][1] <= 50.0
    assert sac["budgets"]["50000"]["bias_norm"]["mean"] == pytest.approx(0.4)  # (20 + 40 + 60) / 3 / 100
    assert sac["budgets"]["50000"]["bias_implied_entropy"]["mean"] == pytest.approx(140.0 - 90.0)
    assert sac["curve"]["bias_q_min"] == pytest.approx([140.0, 200.0])
    # bias.png's scale: the mean |realised return| over every probe of the task, every label and seed: 100 and 200
    assert summary["bias_scales"] == {"Walker2d-v5": pytest.approx(150.0)}
    dpsac = _group(summary, "Walker2d-v5", "dpsac")["bias"]
    assert dpsac["seeds"] == [0, 1] and dpsac["budgets"]["100000"]["bias"]["mean"] == pytest.approx(-85.0)
    assert "bias" not in _group(summary, "Walker2d-v5", "td3")
    assert any("seed(s) 2 have no bias diagnostic" in n for n in summary["notes"])
    table = (out / "table.md").read_text()
    assert "## Estimation bias at 100k steps" in table and "## Normalised estimation bias at 50k steps" in table
    assert "| Walker2d-v5 | 0.00 ± 50.00 (n=3) | no bias diagnostic | -85.00 ± 7.07 (n=2) |" in table
    text = (out / "bias.md").read_text()
    assert "| Walker2d-v5 | SAC | 100k | 3 | 200.00 ± 50.00 | 200.00 ± 0.00 | 0.00 ± 50.00 [" in text
    # --no-figures: the same tables and numbers, no figure drawn
    bare = tmp_path / "no-figures"
    assert main(["report", str(root), "--out", str(bare), "--budgets", "50000", "100000", "--bootstrap-reps", "50",
                 "--no-figures"]) == 0  # fmt: skip
    assert not [p.name for p in bare.iterdir() if p.suffix in (".png", ".pdf")]
    plain = json.loads((bare / "summary.json").read_text())
    assert plain["options"]["figures"] is False and summary["options"]["figures"] is True
    assert plain["files"] == [f for f in summary["files"] if not f.endswith((".png", ".pdf"))]
    for key in ("groups", "bias_scales", "aggregate", "notes"):
        assert plain[key] == summary[key], key
    clock = re.compile(r"\d{4}-\d\d-\d\d \d\d:\d\d")  # the header's, which may tick between the two reports
    assert clock.sub("T", (bare / "bias.md").read_text()) == clock.sub("T", text)


def test_bias_comparison_is_the_difference_of_the_labels_means_with_an_interval(tmp_path: Path) -> None:
    """--compare on the diagnostic: each field's mean(A) - mean(B) against the figure by hand, its interval
    within the bounds the seeds allow, in bias.md and summary.json; a label without the diagnostic is a note.
    Pendulum-v1 has no reference returns, so the rliable aggregate (most of a report's time) is left out."""
    root = tmp_path / "runs"
    k = 50_000
    bias_at_100k = {"sac": [-50.0, 0.0, 50.0], "dpsac": [-90.0, -80.0, -85.0]}

    def returns(label: str, seed: int) -> list[tuple[int, float]]:
        return [(k, 10.0 + seed), (2 * k, 20.0 + 7.0 * seed + (5.0 if label == "dpsac" else 0.0))]

    for label, per_seed in bias_at_100k.items():
        for seed, b in enumerate(per_seed):
            rows = [bias_row(100.0, 100.0, 10.0), bias_row(200.0 + b, 200.0, 20.0)]
            write_run(root, "Pendulum-v1", label, seed, returns(label, seed), total=2 * k, bias=rows)
    write_run(root, "Pendulum-v1", "td3", 0, [(k, 1.0), (2 * k, 2.0)], total=2 * k)
    out = tmp_path / "report"
    args = ["--budgets", "100000", "--bootstrap-reps", "100", "--no-figures", "--compare", "dpsac:sac", "td3:sac"]
    assert main(["report", str(root), "--out", str(out), *args]) == 0
    summary = json.loads((out / "summary.json").read_text())
    (c,) = summary["bias_comparisons"]
    assert (c["env"], c["a"], c["b"], c["step"], c["seeds"]) == ("Pendulum-v1", "dpsac", "sac", 2 * k, [3, 3])
    d = c["mean_difference"]["bias"]
    assert d["point"] == pytest.approx(-85.0)  # -85 against 0
    # every resampled mean of dpsac lies in [-90, -80] and of sac in [-50, 50]: the interval within [-140, -30]
    assert -140.0 <= d["low"] <= d["point"] <= d["high"] <= -30.0
    assert c["mean_difference"]["bias_norm"]["point"] == pytest.approx(-85.0 / 200.0)
    assert c["mean_difference"]["bias_return"] == {"point": 0.0, "low": 0.0, "high": 0.0}  # the same realised
    assert any("no bias diagnostic from td3" in n for n in summary["bias_compare_notes"])
    text = (out / "bias.md").read_text()
    assert "## Comparisons" in text and f"| Pendulum-v1 | 100k | DP-SAC | SAC | 3 v 3 | {-85.0:+.2f} [" in text
    # --compare-window: each seed's mean over its evaluations in the window, both here (bias 0, then its own)
    assert main(["report", str(root), "--out", str(tmp_path / "w"), *args, "--compare-window", "100000"]) == 0
    (w,) = json.loads((tmp_path / "w" / "summary.json").read_text())["bias_comparisons"]
    assert w["mean_difference"]["bias"]["point"] == pytest.approx(-85.0 / 2)
    assert "(`--compare-window`)" in (tmp_path / "w" / "bias.md").read_text()
    # each comparison draws from a generator of its own: after another pair's draws, the same figures
    reversed_pairs = ["--compare", "sac:dpsac", "dpsac:sac"]
    assert main(["report", str(root), "--out", str(tmp_path / "r"), *args[:5], *reversed_pairs]) == 0
    later = json.loads((tmp_path / "r" / "summary.json").read_text())["bias_comparisons"]
    assert [x["a"] for x in later] == ["sac", "dpsac"] and later[1] == c
    assert main(["report", str(root), "--out", str(tmp_path / "plain"), *args[:5]]) == 0  # no --compare: no section
    assert "## Comparisons" not in (tmp_path / "plain" / "bias.md").read_text()
    # the same returns without the diagnostic: its comparisons' draws moved no interval of the returns
    bare = tmp_path / "bare"
    for label, per_seed in bias_at_100k.items():
        for seed in range(len(per_seed)):
            write_run(bare, "Pendulum-v1", label, seed, returns(label, seed), total=2 * k)
    assert main(["report", str(bare), "--out", str(tmp_path / "bare-report"), *args]) == 0
    plain = json.loads((tmp_path / "bare-report" / "summary.json").read_text())
    assert plain["bias_comparisons"] == [] and plain["comparisons"][0]["a"] == "dpsac"
    assert plain["comparisons"][0]["mean_difference"] == summary["comparisons"][0]["mean_difference"]
    assert plain["comparisons"][0]["mean_difference"]["low"] < plain["comparisons"][0]["mean_difference"]["high"]


def test_keep_runs_copies_what_the_report_reads_of_finished_runs(runs_dir: Path, tmp_path: Path) -> None:
    """experiments/keep_runs.py: the records of finished runs only, no checkpoint, and the events once each."""
    (runs_dir / "Hopper-v5" / "sac" / "seed_0" / "checkpoint").mkdir()
    (runs_dir / "Hopper-v5" / "sac" / "seed_0" / "checkpoint" / "buffer.bin").write_bytes(b"x" * 1000)
    (runs_dir / "Hopper-v5" / "sac" / "seed_0" / "progress.csv").write_text("step,alpha\n1000,0.2\n2000,0.17\n")
    dest = tmp_path / "kept"
    script = Path(__file__).parents[1] / "experiments" / "keep_runs.py"
    for _ in range(2):  # twice: a second call adds nothing
        out = subprocess.run([sys.executable, str(script), str(runs_dir), str(dest)], capture_output=True, text=True)
        assert out.returncode == 0, out.stderr
        assert "8 finished runs" in out.stdout  # of 9: the running DP-SAC seed of Hopper-v5 is not one
    kept = {r.name: r for r in load_runs(dest)}
    source = {r.name: r for r in load_runs(runs_dir) if r.finished}
    assert kept.keys() == source.keys()
    for name, run in source.items():
        assert kept[name].finished
        assert np.array_equal(kept[name].steps, run.steps) and np.array_equal(kept[name].returns, run.returns)
    assert not (dest / "Hopper-v5" / "dpsac" / "seed_1").exists()
    assert not (dest / "Hopper-v5" / "sac" / "seed_0" / "checkpoint").exists()
    progress = Path("Hopper-v5") / "sac" / "seed_0" / "progress.csv"  # kept too: the training metrics
    assert (dest / progress).read_bytes() == (runs_dir / progress).read_bytes()
    events = (dest / "_sweep" / "events.jsonl").read_text().splitlines()
    assert events == (runs_dir / "_sweep" / "events.jsonl").read_text().splitlines()


def test_training_metrics_tabulates_each_labels_progress_by_hand(tmp_path: Path) -> None:
    """experiments/training_metrics.py: per label and step, the seeds' means of the progress.csv rows in the window
    (an empty cell left out), and their mean ± S.D.; a run still training is left out; a bad column is one line."""
    rows: dict[int, list[tuple[int, float | str]]] = {
        0: [(4_000, 0.1), (5_000, 0.3), (10_000, 0.5)],
        1: [(4_000, 0.2), (5_000, ""), (10_000, 0.9)],  # "": an empty cell
    }
    for seed, progress in rows.items():
        for label in ("sac", "sb3-sac"):
            evals = [(5_000, 10.0 * (seed + 1)), (10_000, 50.0)]
            d = write_run(tmp_path, "Hopper-v5", label, seed, evals, total=10_000)
            scale = 1 if label == "sac" else 2
            lines = "".join(f"{step},{'' if isinstance(a, str) else repr(scale * a)}\n" for step, a in progress)
            (d / "progress.csv").write_text("step,alpha\n" + lines)
    unfinished = write_run(tmp_path, "Hopper-v5", "sac", 2, [(5_000, 99.0)], state="running", total=10_000)
    (unfinished / "progress.csv").write_text("step,alpha\n5000,9.0\n")
    script = Path(__file__).parents[1] / "experiments" / "training_metrics.py"
    args = [sys.executable, str(script), str(tmp_path), "--steps", "5000", "10000", "--window", "2000"]
    out = subprocess.run([*args, "--metrics", "alpha"], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    table = out.stdout.splitlines()
    # seed 0: (0.1 + 0.3) / 2 at 5k, seed 1: 0.2 (its 5k cell is empty); at 10k 0.5 and 0.9
    assert table[2] == "| Hopper-v5 | sac | 5k | 0 1 | 15.00 ± 7.07 | 0.2000 ± 0.0000 |"
    assert table[3] == f"| Hopper-v5 | sac | 10k | 0 1 | 50.00 ± 0.00 | 0.7000 ± {np.std([0.5, 0.9], ddof=1):.4f} |"
    assert table[4] == "| Hopper-v5 | sb3-sac | 5k | 0 1 | 15.00 ± 7.07 | 0.4000 ± 0.0000 |" and len(table) == 6
    bad = subprocess.run([*args, "--metrics", "entropy"], capture_output=True, text=True)
    assert bad.returncode == 1 and bad.stderr.strip().splitlines() == [
        "training_metrics: no progress.csv column ['entropy']; there are ['alpha', 'step']"
    ]


@pytest.mark.slow  # three reports: about 10 s
def test_parity_pool_joins_the_seeds_of_two_reports_as_one_report_of_all(tmp_path: Path) -> None:
    """experiments/parity_pool.py: seeds 0-2 in one report and 3-4 in another, pooled from their summary.json,
    give the numbers one report of all five gives (the means, S.D., IQMs, ratio and exact permutation p)."""
    a_vals = [100.0, 200.0, 300.0, 400.0, 1000.0]
    b_vals = [110.0, 190.0, 310.0, 390.0, 500.0]
    roots = {"first": [0, 1, 2], "second": [3, 4], "all": [0, 1, 2, 3, 4]}
    for name, seeds in roots.items():
        for seed in seeds:
            for env, scale in (("Hopper-v5", 1.0), ("Walker2d-v5", 2.0)):
                a, b = scale * a_vals[seed], scale * b_vals[seed]
                write_run(tmp_path / name, env, "sac", seed, [(50_000, a / 2), (100_000, a)], total=100_000)
                write_run(tmp_path / name, env, "sb3-sac", seed, [(50_000, b / 3), (100_000, b)], total=100_000)
        args = ["report", str(tmp_path / name), "--out", str(tmp_path / f"{name}-report"), "--budgets", "100000"]
        assert main([*args, "--compare", "sac:sb3-sac", "--bootstrap-reps", "50", "--no-figures"]) == 0
    script = Path(__file__).parents[1] / "experiments" / "parity_pool.py"
    summaries = [str(tmp_path / f"{name}-report" / "summary.json") for name in ("first", "second")]
    out = subprocess.run([sys.executable, str(script), *summaries], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    rows = {line.split("|")[1].strip(): line.split("|") for line in out.stdout.splitlines() if "| 100k |" in line}
    whole = json.loads((tmp_path / "all-report" / "summary.json").read_text())["comparisons"]
    assert set(rows) == {"Hopper-v5", "Walker2d-v5"} and len(whole) == 2
    for c in whole:
        cells = [cell.strip() for cell in rows[c["env"]]]
        assert cells[4] == "0-4 (5 v 5)"
        assert cells[5] == f"{c['a_stat']['mean']:.0f} ± {c['a_stat']['sd']:.0f}"
        assert cells[6] == f"{c['b_stat']['mean']:.0f} ± {c['b_stat']['sd']:.0f}"
        assert cells[7].startswith(f"{c['a_iqm']['point']:.0f} [") and cells[8].startswith(
            f"{c['b_iqm']['point']:.0f} ["
        )
        assert cells[9].startswith(f"{c['mean_difference']['point']:+.0f} [")
        assert cells[10].startswith(f"{c['iqm_ratio']:.2f} [")  # its interval: parity_pool's own resamples
        assert cells[11] == f"{c['iqm_permutation_p']:.2f}"

    def pool(*extra: str) -> subprocess.CompletedProcess[str]:
        return subprocess.run([sys.executable, str(script), *summaries, *extra], capture_output=True, text=True)

    named = pool("--compare", "sb3-sac:sac")  # B against A: the same seeds, the difference negated
    flipped = [line for line in named.stdout.splitlines() if "| Hopper-v5 | 100k | sb3-sac - sac |" in line]
    assert named.returncode == 0 and len(flipped) == 1
    hopper = next(c for c in whole if c["env"] == "Hopper-v5")
    assert flipped[0].split("|")[9].strip().startswith(f"{-hopper['mean_difference']['point']:+.0f} [")
    unknown = pool("--compare", "sac:td3")  # no td3 here: one line, before any table
    assert unknown.returncode != 0 and unknown.stdout == "" and "'sac:td3' needs A:B of the labels" in unknown.stderr
    # the same seed in two files is one run counted twice: refused
    twice = subprocess.run([sys.executable, str(script), summaries[0], summaries[0]], capture_output=True, text=True)
    assert twice.returncode != 0 and "seeds [0, 1, 2] are given twice" in twice.stderr
    # seeds 3-4 given by hand (--value) in place of the second report: the same Hopper-v5 row
    by_hand = [f"Hopper-v5:{label}:{s}={v[s]}" for label, v in (("sac", a_vals), ("sb3-sac", b_vals)) for s in (3, 4)]
    hand = subprocess.run(
        [sys.executable, str(script), summaries[0], *(f"--value={v}" for v in by_hand)], capture_output=True, text=True
    )
    assert hand.returncode == 0, hand.stderr
    assert [line for line in hand.stdout.splitlines() if "| Hopper-v5 |" in line] == [
        line for line in out.stdout.splitlines() if "| Hopper-v5 |" in line
    ]
    # --step: each seed read at 50k from the per-seed curves, though the reports' budget was 100k only
    early = pool("--step", "50000")
    assert early.returncode == 0, early.stderr
    row = next(line for line in early.stdout.splitlines() if "| Hopper-v5 | 50k | sac - sb3-sac |" in line)
    half, third = np.array(a_vals) / 2, np.array(b_vals) / 3
    cells = [cell.strip() for cell in row.split("|")]
    assert cells[5] == f"{half.mean():.0f} ± {half.std(ddof=1):.0f}" and cells[6].startswith(f"{third.mean():.0f} ±")
    missing = pool("--step", "60000")
    assert missing.returncode != 0 and "has no evaluation at --step 60000" in missing.stderr
    bad = subprocess.run([sys.executable, str(script), summaries[0], "--value", "Hopper-v5:sac=3"], capture_output=True)
    assert bad.returncode != 0 and b"--value 'Hopper-v5:sac=3' is invalid: give TASK:LABEL:SEED=RETURN" in bad.stderr


def test_runs_made_under_other_versions_locks_or_cpus_are_warned_of(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """The report names each numeric package whose version differs between the runs, a second lock, and a second
    kind of CPU (its instruction sets, or that a record has none), and says nothing where the runs agree."""
    root = tmp_path / "runs"
    isa = ["avx", "avx2", "fma"]
    for seed in range(3):
        d = write_run(root, "Hopper-v5", "sac", seed, [(1000, 1.0)], total=1000)
        config = json.loads((d / "config.json").read_text())
        config["versions"].update({"jax": "0.10.2", "mujoco": "4.2.0" if seed == 2 else "4.1.0", "numpy": "2.4.6"})
        config["lock"] = {"sha256": "ab" * 32, "header": "", "differences": {}}
        config["hardware"]["cpu_isa"] = isa
        (d / "config.json").write_text(json.dumps(config))
    out = tmp_path / "report"
    assert main(["report", str(root), "--out", str(out), "--bootstrap-reps", "50", "--no-figures"]) == 0
    assert json.loads((out / "summary.json").read_text())["provenance"]["warnings"] == [
        "the runs were made under different mujoco versions: 4.1.0 (2 runs), 4.2.0 (1 run)"
    ]
    assert "warning: the runs were made under different mujoco versions" in capsys.readouterr().err
    d = write_run(root, "Hopper-v5", "sac", 3, [(1000, 1.0)], total=1000)  # an older record: no lock, no ISA
    assert main(["report", str(root), "--out", str(out), "--bootstrap-reps", "50", "--no-figures"]) == 0
    warnings = json.loads((out / "summary.json").read_text())["provenance"]["warnings"]
    assert warnings == [
        "the runs were made under different jax versions: 0.10.2 (3 runs), not recorded (1 run)",
        "the runs were made under different mujoco versions: 4.1.0 (2 runs), 4.2.0 (1 run), not recorded (1 run)",
        "the runs were made under different numpy versions: 2.4.6 (3 runs), not recorded (1 run)",
        "the runs were installed from different locks: abababababab (3 runs), no lock (1 run)",
        "the runs ran on different CPUs: Some CPU (avx avx2 fma) (3 runs), Some CPU (instruction sets not recorded) "
        "(1 run); the same seed gives the same run only with the same versions on the same kind of CPU",
    ]
    assert "**Warning**: the runs ran on different CPUs" in (out / "table.md").read_text()


def test_pages_name_paths_relative_to_the_working_directory_or_the_home_never_a_home_in_full(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    from dpsac.report import shown_path

    home, work = tmp_path / "home" / "someone", tmp_path / "home" / "someone" / "repo"
    work.mkdir(parents=True)
    monkeypatch.setenv("HOME", str(home))
    monkeypatch.chdir(work)
    assert shown_path(str(work / "docs" / "runs")) == "docs/runs"
    assert shown_path(str(home / "parity" / "runs")) == "~/parity/runs"
    assert shown_path("/srv/runs") == "/srv/runs" and shown_path("runs") == "runs"
    assert shown_path("--seeds") == "--seeds"  # a sweep's other arguments pass through
    assert shown_path(str(home)) == str(home)  # the home itself: "~/" alone would read as a typo


def test_the_earlier_findings_are_judged_by_the_plans_rules(tmp_path: Path) -> None:
    """experiments/earlier_findings.py on a report of hand-written runs (each seed's value at 50k and 100k) and a
    study block by hand: each finding holds, does not, or is contradicted as the plan's last addendum says."""
    script = Path(__file__).parents[1] / "experiments" / "earlier_findings.py"
    spec = importlib.util.spec_from_file_location("earlier_findings", script)
    assert spec is not None and spec.loader is not None
    earlier = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(earlier)
    root, k = tmp_path / "runs", 50_000
    # (estimate at 50k, at 100k, entropy part at 100k) per seed; every realised return 100 at 50k and 200 at 100k
    sac = {"Hopper-v5": [(110.0, 150.0, 5.0), (112.0, 160.0, 6.0), (114.0, 170.0, 7.0)],
           "Walker2d-v5": [(130.0, 150.0, 5.0), (132.0, 200.0, 6.0), (134.0, 250.0, 7.0)]}  # fmt: skip
    dpsac = {"Hopper-v5": [(60.0, 150.0, 5.0), (62.0, 160.0, 6.0), (64.0, 170.0, 7.0)],
             "Walker2d-v5": [(130.0, 150.0, 50.0), (132.0, 200.0, 51.0), (134.0, 250.0, 52.0)]}  # fmt: skip
    for label, tasks in (("sac", sac), ("dpsac", dpsac)):
        for env, per_seed in tasks.items():
            for seed, (e50, e100, h100) in enumerate(per_seed):
                rows = [bias_row(e50, 100.0, 5.0), bias_row(e100, 200.0, h100)]
                write_run(root, env, label, seed, [(k, 1.0), (2 * k, 2.0)], total=2 * k, bias=rows)
    options = ReportOptions(reps=50, budgets=(k, 2 * k), compare=(("dpsac", "sac"),), figures=False)
    at_steps = make_report(root, tmp_path / "at-steps", options)

    def comparison(verdict: str, point: float) -> dict[str, Any]:
        return {
            "a": "dpsac",
            "b": "sac",
            "verdict": verdict,
            "mean_difference": {"point": point, "low": point - 50, "high": point + 50},
        }

    study = {"study": {"tasks": {
        "Walker2d-v5": {"comparison": comparison("DP-SAC behind", -300.0), "lowest": comparison("DP-SAC ahead", 80)},
        "Hopper-v5": {"comparison": comparison("no difference shown", 10.0)},
    }}}  # fmt: skip
    judged = {j["finding"]: (j["study"], j["judged"]) for j in earlier.judge_all(study, at_steps)}
    assert judged["DP-SAC returns more than SAC on Walker2d-v5 at 100k"] == (
        "SAC ahead, -300 [-350, -250]; "
        "with its diverged run scored as the task's lowest: DP-SAC ahead, +80 [+30, +130]",
        "contradicted; with its diverged run scored as the task's lowest: holds",
    )
    assert judged["no return difference on Hopper-v5 at 100k"] == ("no difference shown, +10 [-40, +60]", "holds")
    assert judged["SAC's critics overestimate at 50k on Walker2d-v5"][1] == "holds"  # +30, +32, +34
    assert judged["SAC's critics underestimate at 100k on Hopper-v5"][1] == "holds"  # -50, -40, -30
    said, it = judged["SAC's critics underestimate at 100k on Walker2d-v5"]  # -50, 0, +50
    assert said.startswith("+0.0 [") and said.endswith("(3 seeds)") and it == "does not hold"
    said, it = judged["DP-SAC's bias is lower than SAC's at 50k on Hopper-v5"]
    assert said.startswith("-50.0 [") and it == "holds"
    said, it = judged["DP-SAC does not change the entropy part (Hopper-v5 and Walker2d-v5, 50k and 100k)"]
    assert "Walker2d-v5 100k +45.0 [" in said and "Hopper-v5 50k +0.0 [+0.0, +0.0]" in said
    assert it == "does not hold: a difference is shown on Walker2d-v5 at 100k"
    page = earlier.markdown(earlier.judge_all(study, at_steps))
    assert page.splitlines()[2].startswith("4 of the 7 earlier findings hold in the study: no return difference")
    # a study summary without its verdicts is refused by name
    with pytest.raises(earlier.ConfigError, match='has no "study" block'):
        earlier.judge_all({}, at_steps)
    with pytest.raises(earlier.ConfigError, match=r"at_steps summary is invalid: it has no \['bias_comparisons'\]"):
        earlier.judge_all(study, {"groups": []})
