"""A study's scores and verdicts from its runs' records: each seed's score of every kind a plan names, the runs the
trainer stopped as diverged scored by the evaluations they reached (the plan's rule), and each task's comparison
of the variant with the baseline, computed as `dpsac report` compares (the same resamples and seed)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from dpsac.report.compare import compare_values, leader
from dpsac.report.load import RunData
from dpsac.report.stats import evaluation_at, window_mask
from dpsac.study.plan import Score, StudyPlan


def score_of(run: RunData, score: Score, budget: int) -> float | None:
    """``run``'s score of kind ``score`` (None where its evaluations do not reach it)."""
    steps, returns = run.steps, run.returns
    if len(steps) == 0:
        return None
    if score.kind == "window":
        inside = window_mask(steps, budget, score.steps or 0)
        return float(returns[inside].mean()) if inside.any() else None
    if score.kind == "max":
        return float(returns.max())
    i = evaluation_at(steps, budget if score.kind == "at-budget" else (score.steps or 0))
    return None if i is None else float(returns[i])


@dataclass
class TaskScores:
    """One task's scores under one score kind: each label's (seed, score), the diverged runs and what of them
    could not be scored."""

    scored: dict[str, list[tuple[int, float]]]
    diverged: list[str] = field(default_factory=list)  # a line for each diverged run, with how it is scored
    unscored: dict[str, list[int]] = field(default_factory=dict)  # label -> seeds that diverged with no score


def task_scores(plan: StudyPlan, runs: Sequence[RunData], env: str, score: Score) -> TaskScores:
    """The variant's and the baseline's seeds on ``env`` under ``score``: finished runs, and diverged ones scored
    by what they reached."""
    labels = (plan.variant, plan.baseline)
    out = TaskScores({label: [] for label in labels})
    for run in sorted(runs, key=lambda r: r.seed):
        if run.env != env or run.label not in labels or run.seed not in plan.seeds:
            continue
        if not (run.finished or run.state == "diverged"):
            continue
        value = score_of(run, score, plan.budget)
        if run.state == "diverged":
            how = "scored by the evaluations it reached" if value is not None else "no score: it reached none"
            out.diverged.append(f"{env}: seed {run.seed} of {run.label} diverged at step {run.step:,} ({how})")
        if value is None:
            out.unscored.setdefault(run.label, []).append(run.seed)
        else:
            out.scored[run.label].append((run.seed, value))
    return out


def compare(plan: StudyPlan, env: str, scored: dict[str, list[tuple[int, float]]], score: Score) -> dict[str, Any]:
    """The variant against the baseline from each label's (seed, score) pairs, as summary.json holds it."""
    xa, xb = (np.array([v for _, v in sorted(scored[label])]) for label in (plan.variant, plan.baseline))
    window = (score.steps or 0) if score.kind == "window" else 0
    step = plan.budget if score.kind != "at" else (score.steps or 0)
    c = compare_values(
        env, plan.variant, plan.baseline, step, (step, xa), (step, xb), plan.bootstrap_reps, plan.bootstrap_seed, window
    )
    return c.to_dict()


def verdicts(plan: StudyPlan, runs: Sequence[RunData], score: Score) -> dict[str, dict[str, Any]]:
    """Each task's verdict under ``score``: ``{env: {verdict, comparison, diverged, lowest?}}``. Where a diverged
    run reached no score, the verdict is given twice, as the plan's rule says: without it, and with it scored as
    the lowest score of any run of that task (``lowest``)."""
    out: dict[str, dict[str, Any]] = {}
    for env in plan.tasks:
        ts = task_scores(plan, runs, env, score)
        if not all(ts.scored.values()):
            continue  # a label with no scored seed on this task yet
        c = compare(plan, env, ts.scored, score)
        task: dict[str, Any] = {"verdict": leader(c), "comparison": c, "diverged": ts.diverged}
        if ts.unscored:
            floor = min(v for pairs in ts.scored.values() for _, v in pairs)
            with_floor = {k: v + [(s, floor) for s in ts.unscored.get(k, [])] for k, v in ts.scored.items()}
            low = compare(plan, env, with_floor, score)
            task["lowest"] = {"verdict": leader(low), "comparison": low}
        out[env] = task
    return out
