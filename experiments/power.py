"""How likely n seeds a label are to show a difference, by the studies' verdict rule, and how many seeds 80% needs.

    python experiments/power.py --diff 745 --sd 320 320 --seeds 5
    python experiments/power.py --diff 745 --sd 1671 2091 --need 0.8

Each label's seed scores are drawn as normal with the given S.D.s and means differing by ``--diff``; the verdict
is the plans' rule: the 95% stratified percentile bootstrap interval of the difference of means (each label's
seeds resampled apart, 2,000 resamples) lies wholly above 0. Power is the fraction of simulated studies whose
verdict shows the difference, with its binomial standard error. Normal seeds are an assumption: RL seed scores
are often skewed, so read the figures as a guide to the order of magnitude, not to the digit.
"""

from __future__ import annotations

import argparse

import numpy as np


def power(diff: float, sd: tuple[float, float], n: int, trials: int, reps: int, seed: int) -> float:
    """The fraction of ``trials`` simulated studies with ``n`` seeds a label whose interval lies above 0."""
    rng = np.random.default_rng(seed)
    shown = 0
    for _ in range(trials):
        a = rng.normal(0.0, sd[0], n)  # the baseline's seeds
        b = rng.normal(diff, sd[1], n)  # the variant's
        ia = rng.integers(0, n, (reps, n))
        ib = rng.integers(0, n, (reps, n))
        d = b[ib].mean(axis=1) - a[ia].mean(axis=1)  # [reps]
        shown += bool(np.quantile(d, 0.025) > 0)
    return shown / trials


def seeds_needed(diff: float, sd: tuple[float, float], target: float, trials: int, reps: int, seed: int) -> int:
    """The fewest seeds a label (from 5) whose power reaches ``target``; 1,000 where none up to it does.

    From 5: a percentile bootstrap of fewer seeds gives intervals too narrow, so it would pass sooner for that
    reason alone."""
    n = 5
    while n < 1000:
        if power(diff, sd, n, trials, reps, seed) >= target:
            return n
        n = n + 1 if n < 20 else int(n * 1.25)
    return 1000


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--diff", type=float, required=True, help="the variant's mean minus the baseline's")
    p.add_argument("--sd", type=float, nargs=2, required=True, metavar=("SD_BASE", "SD_VARIANT"))
    p.add_argument("--seeds", type=int, default=5, help="seeds a label (default 5)")
    p.add_argument("--need", type=float, default=None, help="also print the seeds a label this power needs")
    p.add_argument("--trials", type=int, default=2000)
    p.add_argument("--reps", type=int, default=2000, help="bootstrap resamples (the plans': 2,000)")
    p.add_argument("--seed", type=int, default=0)
    a = p.parse_args()
    sd = (a.sd[0], a.sd[1])
    pw = power(a.diff, sd, a.seeds, a.trials, a.reps, a.seed)
    se = (pw * (1 - pw) / a.trials) ** 0.5
    print(f"difference {a.diff:g}, S.D. {sd[0]:g} / {sd[1]:g}, {a.seeds} seeds a label: power {pw:.2f} ± {se:.2f}")
    if a.need is not None:
        n = seeds_needed(a.diff, sd, a.need, a.trials // 4, a.reps // 2, a.seed)
        print(f"seeds a label for power {a.need:g}: {n}")


if __name__ == "__main__":
    main()
