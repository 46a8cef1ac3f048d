"""How often the parity target's IQM ratio falls below 0.9 when there is no difference at all.

    python experiments/parity_null.py ~/parity/runs/report-root [--budgets 50000 100000]

The root is what ``dpsac report`` reads (``experiments/parity.sh`` links the complete dpsac/SB3 pairs into
<OUT>/report-root), read the same way. For each task, algorithm and budget, the runs of dpsac and SB3 are pooled
and split into two groups of the observed sizes in every way there is (252 ways for 5 seeds against 5): if both
implementations learned alike, each split is as likely as the one observed. Printed: the observed IQM ratio
dpsac / SB3 (each seed scored by its evaluation at the budget, as the target reads it), the share of splits
whose ratio is below 0.9 (how often the target fails by chance alone), and the share at or below the observed
one (a one-sided exact permutation p-value).
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from dpsac.report.compare import iqm, relabelled_iqms
from dpsac.report.load import load_runs
from dpsac.report.stats import make_groups


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("root", type=Path)
    p.add_argument("--budgets", type=int, nargs="+", default=[50_000, 100_000])
    ns = p.parse_args()
    groups = {(g.env, g.label): g for g in make_groups(load_runs(ns.root)) if g.has_curve}
    print("| task | step | algo | IQM ratio | P(ratio < 0.9), no difference | P(ratio <= observed), no difference |")
    print("|---|---|---|---|---|---|")
    for env in sorted({env for env, _ in groups}):
        for algo in ("sac", "td3"):
            ours, theirs = groups.get((env, algo)), groups.get((env, f"sb3-{algo}"))
            for step in ns.budgets:
                va = None if ours is None else ours.values_at(step)
                vb = None if theirs is None else theirs.values_at(step)
                if va is None or vb is None:
                    continue  # a label or a seed not there yet
                xa, xb = va[1], vb[1]
                observed = float(iqm(xa) / iqm(xb))
                ia, ib = relabelled_iqms(xa, xb, np.random.default_rng(0))
                null = ia / ib
                print(
                    f"| {env} | {step // 1000}k | {algo.upper()} | {observed:.2f} | "
                    f"{np.mean(null < 0.9):.2f} | {np.mean(null <= observed + 1e-12):.2f} |"
                )


if __name__ == "__main__":
    main()
