"""Pairs of labels compared on each task at fixed budgets: is A behind B, and by how much?

For each pair (A, B), task and budget: each label's mean ± S.D. and IQM across seeds, the difference of the
means A - B with its 95% stratified-bootstrap interval (the seeds of A and of B resampled apart, each label a
stratum), and the ratio of the IQMs with its interval from the same resamples. Where the interval of the
difference contains 0 the verdict is "no difference shown".
Used for parity (dpsac's sac against sb3-sac) and for any two algorithms (dpsac against sac).
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

import numpy as np

from dpsac.config import ConfigError
from dpsac.report.stats import Group, Stat, display, fmt_steps

LEVEL = 0.95
MIN_SEEDS = 2  # a bootstrap over one seed has no spread: no interval, no verdict


def iqm(x: np.ndarray, axis: int = -1) -> np.ndarray:
    """Interquartile mean: the mean of the middle half, trimming floor(n / 4) values at each end (as
    scipy.stats.trim_mean(x, 0.25), which rliable uses): for 5 seeds, the mean of the middle 3."""
    x = np.sort(x, axis=axis)
    n = x.shape[axis]
    cut = n // 4
    return np.take(x, np.arange(cut, n - cut), axis=axis).mean(axis=axis)


PERMUTATIONS = 20_000  # the relabellings drawn where there are more than this many in all


def relabellings(n_pool: int, n_a: int, rng: np.random.Generator) -> np.ndarray:
    """The ways to relabel ``n_pool`` pooled seeds as ``n_a`` of A and the rest B, as masks [ways, n_pool] (True:
    A): all of them where there are at most ``PERMUTATIONS`` (252 for 5 seeds against 5), else that many, the
    first the observed labelling (the first ``n_a`` seeds A) and the rest drawn at random."""
    ways = math.comb(n_pool, n_a)
    if ways <= PERMUTATIONS:
        masks = np.zeros((ways, n_pool), bool)
        for row, idx in enumerate(itertools.combinations(range(n_pool), n_a)):
            masks[row, list(idx)] = True
        return masks
    masks = np.zeros((PERMUTATIONS, n_pool), bool)
    masks[0, :n_a] = True  # the observed labelling counts once, so that a p-value is never 0
    order = np.argsort(rng.random((PERMUTATIONS - 1, n_pool)), axis=1)
    np.put_along_axis(masks[1:], order[:, :n_a], True, axis=1)
    return masks


def relabelled_iqms(xa: np.ndarray, xb: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """IQM(A) and IQM(B) under every relabelling of the pooled seeds (``relabellings``): two arrays [ways]."""
    pool, n = np.concatenate([xa, xb]), len(xa)
    masks = relabellings(len(pool), n, rng)
    a = np.sort(np.where(masks, pool, np.nan), axis=1)[:, :n]  # each relabelling's A, sorted (NaNs last)
    b = np.sort(np.where(masks, np.nan, pool), axis=1)[:, : len(pool) - n]
    return iqm(a), iqm(b)


def iqm_permutation_p(xa: np.ndarray, xb: np.ndarray, rng: np.random.Generator) -> float:
    """Two-sided permutation p-value of IQM(A) - IQM(B): the share of the relabellings of the pooled seeds
    (group sizes kept) whose |IQM difference| is at least the observed one. If both learned alike, every
    relabelling is as likely as the observed one."""
    observed = abs(float(iqm(xa) - iqm(xb)))
    ia, ib = relabelled_iqms(xa, xb, rng)
    return float(np.mean(np.abs(ia - ib) >= observed - 1e-9 * max(1.0, observed)))


def parse_pairs(items: Sequence[str]) -> list[tuple[str, str]]:
    pairs = []
    for item in items:
        a, sep, b = item.partition(":")
        if not sep or not a or not b or a == b:
            raise ConfigError(f"--compare {item!r} is invalid: must be A:B with two different labels, e.g. sac:sb3-sac")
        pairs.append((a, b))
    return pairs


def point_interval(t: tuple[float, float, float]) -> dict[str, float]:
    """(point, CI low, CI high) as summary.json writes it."""
    return {"point": t[0], "low": t[1], "high": t[2]}


@dataclass(frozen=True)
class Comparison:
    env: str
    a: str
    b: str
    step: int  # the evaluation step read (the last common one at or before the budget)
    budget: int
    a_stat: Stat
    b_stat: Stat
    a_iqm: tuple[float, float, float]  # point, CI low, CI high
    b_iqm: tuple[float, float, float]
    diff: tuple[float, float, float]  # mean(A) - mean(B), CI low, CI high
    iqm_ratio: float  # IQM(A) / IQM(B)
    iqm_ratio_ci: tuple[float, float]  # its percentile bootstrap interval, from the resamples of the IQMs' intervals
    iqm_p: float  # two-sided permutation p-value of IQM(A) - IQM(B) (iqm_permutation_p)
    window: int = 0  # each seed's score: the mean of its evaluations in (step - window, step]; 0: the one at step

    @property
    def verdict(self) -> str:
        if min(self.a_stat.n, self.b_stat.n) < MIN_SEEDS:
            return f"too few seeds (under {MIN_SEEDS})"
        _, lo, hi = self.diff
        if lo > 0:
            return f"{display(self.a)} ahead"
        if hi < 0:
            return f"{display(self.a)} behind"
        return "no difference shown"

    def to_dict(self) -> dict[str, Any]:
        return {
            "env": self.env,
            "a": self.a,
            "b": self.b,
            "budget": self.budget,
            "step": self.step,
            "a_stat": self.a_stat.to_dict(),
            "b_stat": self.b_stat.to_dict(),
            "a_iqm": point_interval(self.a_iqm),
            "b_iqm": point_interval(self.b_iqm),
            "mean_difference": point_interval(self.diff),
            "iqm_ratio": self.iqm_ratio,
            "iqm_ratio_ci": {"low": self.iqm_ratio_ci[0], "high": self.iqm_ratio_ci[1]},
            "iqm_permutation_p": self.iqm_p,
            "window": self.window,
            "verdict": self.verdict,
        }


def _interval(samples: np.ndarray) -> tuple[float, float]:
    alpha = (1.0 - LEVEL) / 2.0
    levels = [alpha, 1.0 - alpha]
    with np.errstate(invalid="ignore"):  # inf - inf, when interpolating between two infinite resamples
        bounds = np.quantile(samples, levels)
    if np.isinf(samples).any() and not np.isnan(samples).any():
        # such a bound is nan: it is the nearest resample instead
        bounds = np.where(np.isnan(bounds), np.quantile(samples, levels, method="nearest"), bounds)
    return float(bounds[0]), float(bounds[1])


def resample(x: np.ndarray, reps: int, rng: np.random.Generator) -> np.ndarray:
    """``reps`` bootstrap resamples of one label's seeds, [reps, seeds]: a stratum of the stratified bootstrap."""
    return x[rng.integers(0, len(x), size=(reps, len(x)))]


def mean_difference(xa: np.ndarray, xb: np.ndarray, reps: int, rng: np.random.Generator) -> tuple[float, float, float]:
    """mean(A) - mean(B) with its 95% stratified-bootstrap interval (the seeds of A and of B resampled apart)."""
    d = resample(xa, reps, rng).mean(axis=1) - resample(xb, reps, rng).mean(axis=1)
    return float(xa.mean() - xb.mean()), *_interval(d)


def compare_values(
    env: str,
    a: str,
    b: str,
    budget: int,
    at_a: tuple[int, np.ndarray],
    at_b: tuple[int, np.ndarray],
    reps: int,
    seed: int,
    window: int = 0,
) -> Comparison:
    """A against B from each seed's score (``at_a``, ``at_b``: the step read and the [seeds] values): the means,
    the IQMs with their percentile bootstrap intervals (the seeds of each label resampled apart), the difference
    of the means with its interval, the IQM ratio with its interval (the same resamples: IQM(A*) / IQM(B*)) and
    the permutation p-value of the IQM difference.

    Its generators are its own, made from ``seed``, so that its intervals do not depend on which other
    comparisons a report makes, or in what order (a new task or pair moves none of them)."""
    (step_a, xa), (step_b, xb) = at_a, at_b
    rng = np.random.default_rng(seed)
    perm_rng = np.random.default_rng([seed, 1])  # apart, so that adding the p-values moved no interval
    ra, rb = resample(xa, reps, rng), resample(xb, reps, rng)  # [reps, seeds of A], [reps, seeds of B]
    d = ra.mean(axis=1) - rb.mean(axis=1)
    ia, ib = float(iqm(xa)), float(iqm(xb))
    rra, rrb = iqm(ra), iqm(rb)
    with np.errstate(divide="ignore", invalid="ignore"):  # a resample whose IQM(B) is 0 gives inf: kept, it is one
        ratios = rra / rrb
    return Comparison(
        env=env,
        a=a,
        b=b,
        step=min(step_a, step_b),
        budget=budget,
        a_stat=Stat.of(xa, step_a),
        b_stat=Stat.of(xb, step_b),
        a_iqm=(ia, *_interval(rra)),
        b_iqm=(ib, *_interval(rrb)),
        diff=(float(xa.mean() - xb.mean()), *_interval(d)),
        iqm_ratio=ia / ib if ib != 0 else math.nan,
        iqm_ratio_ci=_interval(ratios),
        iqm_p=iqm_permutation_p(xa, xb, perm_rng),
        window=window,
    )


def compare(
    groups: Sequence[Group],
    pairs: Sequence[tuple[str, str]],
    budgets: Sequence[int],
    reps: int,
    seed: int,
    window: int = 0,
) -> tuple[list[Comparison], list[str]]:
    """Every pair on every task where both labels have runs, at every budget both reached; and notes on the rest.

    ``window`` > 0: each seed's score at a budget is the mean of its evaluations in (budget - window, budget].
    """
    by_key = {(g.env, g.label): g for g in groups if g.has_curve}
    out: list[Comparison] = []
    notes: list[str] = []

    def read(g: Group, budget: int) -> tuple[int, np.ndarray] | None:
        return g.window_at(budget, window)

    for env, a, b, budget, va, vb in pair_readings(by_key, pairs, budgets, read, "compare", "no runs of", notes):
        if va[0] != vb[0]:
            notes.append(f"compare {a}:{b} on {env} at {fmt_steps(budget)}: read at {va[0]} and {vb[0]}")
        out.append(compare_values(env, a, b, budget, va, vb, reps, seed, window))
    return out, notes


G = TypeVar("G")
R = TypeVar("R")


def pair_readings(
    by_key: Mapping[tuple[str, str], G],
    pairs: Sequence[tuple[str, str]],
    budgets: Sequence[int],
    read: Callable[[G, int], R | None],
    what: str,
    missing: str,
    notes: list[str],
) -> Iterator[tuple[str, str, str, int, R, R]]:
    """(task, A, B, budget, A's reading, B's reading) for every pair on every task where both labels have a
    group in ``by_key``, at every budget both reached (``read`` not None); a note in ``notes`` for each of the
    rest (``what``: the notes' first word; ``missing``: what is said of a label with no group on a task)."""
    for a, b in pairs:
        envs = sorted({env for env, label in by_key if label in (a, b)})
        if not envs:
            notes.append(f"{what} {a}:{b}: {missing} either label")
        for env in envs:
            ga, gb = by_key.get((env, a)), by_key.get((env, b))
            if ga is None or gb is None:
                notes.append(f"{what} {a}:{b} on {env}: {missing} {a if ga is None else b}")
                continue
            for budget in budgets:
                ra, rb = read(ga, budget), read(gb, budget)
                if ra is None or rb is None:
                    notes.append(f"{what} {a}:{b} on {env} at {fmt_steps(budget)}: not every seed got there yet")
                    continue
                yield env, a, b, budget, ra, rb


def _ms(s: Stat) -> str:
    sd = "" if math.isnan(s.sd) else f" ± {s.sd:.0f}"
    return f"{s.mean:.0f}{sd} (n={s.n})"


def _ci(t: tuple[float, float, float]) -> str:
    return f"{t[0]:.0f} [{t[1]:.0f}, {t[2]:.0f}]"


def leader(c: Mapping[str, Any]) -> str:
    """A comparison's verdict as summary.json holds it, worded by the label ahead: "A behind" reads "B ahead"."""
    return f"{display(c['b'])} ahead" if c["verdict"] == f"{display(c['a'])} behind" else str(c["verdict"])


def signed_interval(d: Mapping[str, float], digits: int = 0) -> str:
    """A difference as summary.json holds it (point, low, high), signed: "+40 [+10, +70]"."""
    return f"{d['point']:+.{digits}f} [{d['low']:+.{digits}f}, {d['high']:+.{digits}f}]"


def ratio(c: Comparison) -> str:
    """The IQM ratio with its interval, as compare.md and experiments/parity_pool.py print it."""
    return f"{c.iqm_ratio:.2f} [{c.iqm_ratio_ci[0]:.2f}, {c.iqm_ratio_ci[1]:.2f}]"


def compare_markdown(
    comparisons: Sequence[Comparison], notes: Sequence[str], header: Sequence[str], window: int = 0
) -> str:
    lines = ["# Pairwise comparisons", "", *(f"{h}\n" for h in header)]
    if window:
        lines += [
            f"Each seed's score at a step is the mean of its evaluations in (step - {fmt_steps(window)}, step] "
            "(`--compare-window`), not its one evaluation at that step.",
            "",
        ]
    lines += [
        "For each task and budget: each label's mean ± S.D. across seeds and its IQM (interquartile mean) with a "
        f"{LEVEL:.0%} bootstrap interval; the difference of the means A - B with its {LEVEL:.0%} stratified-"
        "bootstrap interval (the seeds of A and of B resampled apart); IQM(A) / IQM(B) with its interval (the same "
        "resamples); and p, the two-sided "
        "permutation p-value of IQM(A) - IQM(B) (the share of the ways to relabel the pooled seeds as A and B "
        f"whose IQM difference is at least as large: all of them, or {PERMUTATIONS:,} at random where there are "
        "more). Where the interval of the difference contains 0, no difference is shown.",
        "",
        "| task | step | A | B | A: mean ± S.D. | B: mean ± S.D. | A: IQM [95% CI] | B: IQM [95% CI] "
        "| A - B [95% CI] | IQM A / B [95% CI] | p | verdict |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for c in comparisons:
        lines.append(
            f"| {c.env} | {fmt_steps(c.step)} | {display(c.a)} | {display(c.b)} | {_ms(c.a_stat)} | {_ms(c.b_stat)} "
            f"| {_ci(c.a_iqm)} | {_ci(c.b_iqm)} | {_ci(c.diff)} | {ratio(c)} | {c.iqm_p:.2f} | {c.verdict} |"
        )
    if notes:
        lines += ["", "Notes:", "", *(f"- {n}" for n in notes)]
    return "\n".join(lines) + "\n"
