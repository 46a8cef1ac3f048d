"""What the runs under RUNS did in training, label by label: their progress.csv metrics at a few steps.

    python experiments/training_metrics.py docs/parity/runs --task Hopper-v5 --steps 10000 25000 50000 100000

Evaluations say how well two implementations learn; this says whether they train alike on the way: for each
label (dpsac's ``sac``, SB3's ``sb3-sac``, ...) and each metric (the temperature, SAC's entropy, the critics' and
the policy's losses: the columns dpsac and SB3's runs share), every seed's mean over the progress.csv rows in
(step - window, step], and their mean and S.D. over seeds, beside each seed's evaluation return at that step.
One line per label and step, with the seeds' values in seed order; the runs need only their records
(``experiments/keep_runs.py`` keeps progress.csv).
"""

from __future__ import annotations

import argparse
import math
from collections import defaultdict
from pathlib import Path

import numpy as np

from dpsac.config import ConfigError
from dpsac.report.load import RunData, load_runs
from dpsac.runs import read_csv

METRICS = ("alpha", "entropy", "critic_loss", "policy_loss")


def window_means(
    rows: list[dict[str, str]], steps: list[int], window: int, metrics: list[str]
) -> dict[int, dict[str, float]]:
    """{step: {metric: mean of the rows in (step - window, step]}} from one progress.csv's rows (NaN: no value)."""
    out: dict[int, dict[str, float]] = {}
    for step in steps:
        inside = [r for r in rows if step - window < int(float(r["step"])) <= step]
        out[step] = {}
        for m in metrics:
            vals = [float(r[m]) for r in inside if r.get(m) not in (None, "")]
            out[step][m] = float(np.mean(vals)) if vals else math.nan
    return out


def eval_at(run: RunData, step: int) -> float:
    hit = np.flatnonzero(run.steps == step)
    return float(run.returns[hit[0]]) if hit.size else math.nan


def mean_sd(values: list[float]) -> str:
    """mean ± S.D. over seeds, to the decimals the mean's size calls for."""
    mean, sd = float(np.mean(values)), float(np.std(values, ddof=1)) if len(values) > 1 else 0.0
    places = 0 if abs(mean) >= 100 else 2 if abs(mean) >= 1 else 4
    return f"{mean:.{places}f} ± {sd:.{places}f}"


def table(
    runs: list[RunData], progress: dict[Path, list[dict[str, str]]], steps: list[int], window: int, metrics: list[str]
) -> list[str]:
    by_label: dict[tuple[str, str], list[RunData]] = defaultdict(list)
    for run in sorted(runs, key=lambda r: (r.env, r.label, r.seed)):
        by_label[(run.env, run.label)].append(run)
    header = ["task", "label", "step", "seeds", "eval return", *metrics]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for (env, label), group in by_label.items():
        means = {run.seed: window_means(progress[run.path], steps, window, metrics) for run in group}
        for step in steps:
            cells = [env, label, f"{step // 1000}k", " ".join(str(r.seed) for r in group)]
            for values in (
                [eval_at(r, step) for r in group],
                *([means[r.seed][step][m] for r in group] for m in metrics),
            ):
                ok = [v for v in values if math.isfinite(v)]
                cells.append(mean_sd(ok) if ok else "")
            lines.append("| " + " | ".join(cells) + " |")
    return lines


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, help="a sweep's --out, or kept records: <runs>/<task>/<label>/seed_<k>/")
    p.add_argument("--task", help="only this task (default: every task found)")
    p.add_argument("--labels", nargs="+", help="only these labels (default: every label found)")
    p.add_argument("--steps", nargs="+", type=int, default=[10_000, 25_000, 50_000, 100_000])
    p.add_argument("--window", type=int, default=5_000, help="steps of progress.csv each value averages")
    p.add_argument("--metrics", nargs="+", default=list(METRICS), help=f"progress.csv columns ({', '.join(METRICS)})")
    ns = p.parse_args()
    if ns.window <= 0 or any(s <= 0 for s in ns.steps):
        raise SystemExit(f"training_metrics: --window {ns.window} and --steps {ns.steps} must be positive")
    try:
        found = load_runs(ns.runs)
    except ConfigError as e:
        raise SystemExit(f"training_metrics: {e}") from None
    runs = [
        r
        for r in found
        if (ns.task is None or r.env == ns.task)
        and (ns.labels is None or r.label in ns.labels)
        and r.finished  # a run still training would mix its early steps into the later ones' seeds
        and (r.path / "progress.csv").exists()
    ]
    if not runs:
        raise SystemExit(f"training_metrics: no finished run with a progress.csv under {ns.runs} (task={ns.task!r})")
    progress = {r.path: read_csv(r.path / "progress.csv") for r in runs}  # each file read once
    columns = {c for rows in progress.values() for row in rows for c in row}
    unknown = [m for m in ns.metrics if m not in columns]
    if unknown:
        raise SystemExit(f"training_metrics: no progress.csv column {unknown}; there are {sorted(columns)}")
    print("\n".join(table(runs, progress, ns.steps, ns.window, ns.metrics)))


if __name__ == "__main__":
    main()
