"""Curves and Table 2's numbers: seeds aligned on their common evaluation steps, both readings of the paper's
"max evaluation reward" (SPEC A7), the final return and the return at fixed budgets.

Seeds are never averaged over steps some of them lack: a curve is the steps every seed of it evaluated at,
and what that leaves out is said in the group's notes.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from dpsac.report.load import RunData

# The paper's Table 2 column order, then any other label alphabetically
PAPER_ORDER = ("sac", "td3", "dpsac")
DISPLAY = {"sac": "SAC", "td3": "TD3", "dpsac": "DP-SAC", "sb3-sac": "SB3 SAC", "sb3-td3": "SB3 TD3"}


def display(label: str) -> str:
    return DISPLAY.get(label, label)


def label_order(label: str) -> tuple[int, str]:
    return (PAPER_ORDER.index(label), "") if label in PAPER_ORDER else (len(PAPER_ORDER), label)


def sample_sd(x: np.ndarray) -> float:
    """The S.D. across seeds with n - 1 in the denominator; NaN for a single seed (nothing to spread)."""
    return float(np.std(x, ddof=1)) if len(x) > 1 else math.nan


def fmt_steps(step: int | float) -> str:
    """300000 -> '300k', 1000000 -> '1M', 1500 -> '1.5k'."""
    for div, suffix in ((1_000_000, "M"), (1_000, "k")):
        if abs(step) >= div:
            return f"{step / div:g}{suffix}"
    return f"{step:g}"


@dataclass(frozen=True)
class Stat:
    """A number of Table 2: mean over seeds, S.D. across seeds, how many seeds, and at which step."""

    mean: float
    sd: float
    n: int
    step: int | None = None

    @staticmethod
    def of(values: np.ndarray, step: int | None = None) -> Stat:
        return Stat(float(np.mean(values)), sample_sd(values), len(values), step)

    def to_dict(self) -> dict[str, Any]:
        return {"mean": self.mean, "sd": None if math.isnan(self.sd) else self.sd, "n": self.n, "step": self.step}


@dataclass(frozen=True)
class Group:
    """One curve of Figure 4: the runs of one label on one task, aligned on their common evaluation steps."""

    env: str
    label: str
    runs: tuple[RunData, ...]  # every run found, in seed order
    seeds: tuple[int, ...]  # the seeds in the curve: those with at least one evaluation
    steps: np.ndarray  # [T] the evaluation steps common to all of them
    values: np.ndarray  # [seeds, T] mean evaluation return
    notes: tuple[str, ...]

    @property
    def n(self) -> int:
        return len(self.seeds)

    @property
    def has_curve(self) -> bool:
        return self.n > 0 and len(self.steps) > 0

    @property
    def complete(self) -> bool:
        """Every run finished, and the curve reaches the end of every one of them."""
        used = [r for r in self.runs if r.seed in self.seeds]
        return self.has_curve and all(r.finished and r.steps[-1] == self.steps[-1] for r in used)

    def peak_of_mean(self) -> Stat:
        """Reading 1: the highest point of the seed-mean curve (± the S.D. across seeds at that step)."""
        i = int(np.argmax(self.values.mean(axis=0)))
        return Stat.of(self.values[:, i], int(self.steps[i]))

    def mean_of_peaks(self) -> Stat:
        """Reading 2: each seed's own highest evaluation, averaged over seeds (± their S.D.)."""
        return Stat.of(self.values.max(axis=1))

    def final(self) -> Stat:
        return Stat.of(self.values[:, -1], int(self.steps[-1]))

    def values_at(self, budget: int) -> tuple[int, np.ndarray] | None:
        """(step, [seeds] values) of the last common evaluation at or before ``budget``, where every seed got as
        far as ``budget``."""
        i = evaluation_at(self.steps, budget) if self.has_curve else None
        return None if i is None else (int(self.steps[i]), self.values[:, i])

    def window_at(self, budget: int, window: int) -> tuple[int, np.ndarray] | None:
        """As ``values_at``, each seed's value the mean of its evaluations in (budget - window, budget]: a score
        less at the mercy of one evaluation's noise; ``window`` 0 is ``values_at`` itself."""
        at = self.values_at(budget)
        if at is None or window == 0:
            return at
        step = at[0]
        return step, self.values[:, window_mask(self.steps, step, window)].mean(axis=1)

    def at_budget(self, budget: int) -> Stat | None:
        at = self.values_at(budget)
        return None if at is None else Stat.of(at[1], at[0])


def evaluation_at(steps: np.ndarray, budget: int) -> int | None:
    """The index of the last evaluation at or before ``budget``, where the curve ``steps`` reaches it."""
    if steps[-1] < budget:
        return None
    i = int(np.searchsorted(steps, budget, side="right")) - 1
    return None if i < 0 else i


def window_mask(steps: np.ndarray, step: int, window: int) -> np.ndarray:
    """The evaluations in (step - window, step], whose mean is a seed's score under ``--compare-window``."""
    return (steps > step - window) & (steps <= step)


def make_group(env: str, label: str, group_runs: Sequence[RunData]) -> Group:
    group_runs = sorted(group_runs, key=lambda r: r.seed)
    notes: list[str] = []
    name = f"{env} / {display(label)}"
    for r in group_runs:
        notes += [f"{name}: {p}" for p in r.problems]
        if not r.finished:
            total = "?" if r.total_steps is None else str(r.total_steps)
            notes.append(f"{name}: seed {r.seed} is {r.state} at step {r.step} of {total}")
    with_evals = [r for r in group_runs if len(r.steps)]
    for r in group_runs:
        if not len(r.steps):
            notes.append(f"{name}: seed {r.seed} has no evaluation yet; left out")
    if not with_evals:
        return Group(env, label, tuple(group_runs), (), np.zeros(0, np.int64), np.zeros((0, 0)), tuple(notes))
    common = with_evals[0].steps
    for r in with_evals[1:]:
        common = np.intersect1d(common, r.steps)
    if len(common) == 0:
        notes.append(f"{name}: its seeds share no evaluation step; no curve")
    else:
        left_out = []
        for r in with_evals:
            extra = np.setdiff1d(r.steps, common)
            if len(extra):
                left_out.append(f"{len(extra)} evaluation(s) of seed {r.seed} (up to step {int(r.steps[-1])})")
        if left_out:
            notes.append(
                f"{name}: the curve and its statistics use the {len(common)} evaluation steps common to all "
                f"{len(with_evals)} seeds (up to step {int(common[-1])}); left out: " + ", ".join(left_out)
            )
    values = np.array([r.returns[np.searchsorted(r.steps, common)] for r in with_evals]).reshape(len(with_evals), -1)
    return Group(env, label, tuple(group_runs), tuple(r.seed for r in with_evals), common, values, tuple(notes))


def make_groups(all_runs: Sequence[RunData]) -> list[Group]:
    """One group per (task, label), tasks alphabetically, labels in the paper's column order."""
    keys = sorted({(r.env, r.label) for r in all_runs}, key=lambda k: (k[0], label_order(k[1])))
    return [make_group(env, label, [r for r in all_runs if (r.env, r.label) == (env, label)]) for env, label in keys]


def missing_seed_notes(groups: Sequence[Group]) -> list[str]:
    """Seeds some curve has and another lacks: said, since means over different seed sets compare less well."""
    everyone = sorted({s for g in groups for s in g.seeds})
    notes = []
    for g in groups:
        missing = [s for s in everyone if s not in g.seeds]
        if missing and g.has_curve:
            notes.append(
                f"{g.env} / {display(g.label)}: {g.n} seed(s) ({', '.join(map(str, g.seeds))}); "
                f"missing seed(s) {', '.join(map(str, missing))} that other curves have"
            )
    return notes


def bootstrap_band(values: np.ndarray, reps: int, seed: int, level: float = 0.95) -> tuple[np.ndarray, np.ndarray]:
    """Percentile bootstrap CI of the mean over seeds at each step ([seeds, T] -> two [T] arrays).

    One resample of seeds serves all steps, so the band is as smooth as the curve.
    """
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, values.shape[0], size=(reps, values.shape[0]))  # [reps, seeds]
    means = values[idx].mean(axis=1)  # [reps, T]
    alpha = (1.0 - level) / 2.0
    lo, hi = np.quantile(means, [alpha, 1.0 - alpha], axis=0)
    return lo, hi
