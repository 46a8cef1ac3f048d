"""How often the parity target's IQM ratio falls below 0.9 when there is no difference at all.

    python benchmarks/parity_null.py ~/parity/runs [--seeds 0 1 2 3 4] [--budgets 50000 100000]

For each task, algorithm and budget of a parity root (``benchmarks/parity.sh``'s layout: <task>/<algo>/seed_k
and <task>/sb3-<algo>/seed_k), the 2n runs of dpsac and SB3 are pooled and split into two groups of n in every
way there is (252 ways for 5 seeds against 5): if both implementations learned alike, each split is as likely
as the one observed. Printed: the observed IQM ratio dpsac / SB3 (each seed scored by its evaluation at the
budget, as the target reads it), the share of splits whose ratio is below 0.9 (how often the target fails by
chance alone), and the share at or below the observed one (a one-sided exact permutation p-value).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dpsac.report.compare import iqm, relabelled_iqms
from dpsac.runs import read_csv


def score(run_dir: Path, step: int) -> float | None:
    """The run's mean evaluation return at ``step``, or None where it has none (yet)."""
    path = run_dir / "eval.csv"
    rows = {int(r["step"]): float(r["return_mean"]) for r in read_csv(path)} if path.exists() else {}
    return rows.get(step)


def null_ratios(ours: list[float], theirs: list[float]) -> np.ndarray:
    """IQM(A) / IQM(B) over every split of the pooled runs into groups of the observed sizes."""
    ia, ib = relabelled_iqms(np.array(ours), np.array(theirs), np.random.default_rng(0))
    return np.asarray(ia / ib)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=Path)
    p.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    p.add_argument("--budgets", type=int, nargs="+", default=[50_000, 100_000])
    ns = p.parse_args()
    print("| task | step | algo | IQM ratio | P(ratio < 0.9), no difference | P(ratio <= observed), no difference |")
    print("|---|---|---|---|---|---|")
    for task_dir in sorted(d for d in ns.root.iterdir() if (d / "sac").is_dir() or (d / "td3").is_dir()):
        for algo in ("sac", "td3"):
            for step in ns.budgets:
                ours = [score(task_dir / algo / f"seed_{s}", step) for s in ns.seeds]
                theirs = [score(task_dir / f"sb3-{algo}" / f"seed_{s}", step) for s in ns.seeds]
                if any(x is None for x in ours + theirs):
                    continue  # a seed not there yet
                a, b = [float(x) for x in ours if x is not None], [float(x) for x in theirs if x is not None]
                observed = float(iqm(np.array(a)) / iqm(np.array(b)))
                null = null_ratios(a, b)
                print(
                    f"| {task_dir.name} | {step // 1000}k | {algo.upper()} | {observed:.2f} | "
                    f"{np.mean(null < 0.9):.2f} | {np.mean(null <= observed + 1e-12):.2f} |"
                )


if __name__ == "__main__":
    main()
