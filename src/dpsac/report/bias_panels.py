"""The estimation-bias diagnostic (``--bias-episodes``) in the report: through training, and at the budgets.

Each run's eval.csv holds, per evaluation, the critics' mean estimate min_i Q_i(s_t, a_t) over the diagnostic's
steps, the mean realised (soft) return, their difference (the bias), the bias over |realised return| (the
normalised bias), and the entropy part realised and implied (``dpsac.bias``). Here they are aligned across seeds
on the curve's evaluation steps, as the returns are, and drawn as TD3's paper draws its Figure 1: the estimate
and the realised return on one panel, the normalised bias below.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dpsac.report.compare import LEVEL, MIN_SEEDS, mean_difference, pair_readings, point_interval
from dpsac.report.stats import Group, Stat, bootstrap_band, display, evaluation_at, fmt_steps, window_mask
from dpsac.report.tables import Section

# What the report reads of the diagnostic, and what each is called in its tables
FIELDS = {
    "bias_q_min": "estimate",
    "bias_return": "realised",
    "bias": "bias",
    "bias_norm": "normalised bias",
    "bias_entropy": "entropy part",
    "bias_implied_entropy": "implied entropy part",
}


@dataclass(frozen=True)
class BiasGroup:
    """One label on one task: each field [seeds, T] on the return curve's steps, for the seeds that have it."""

    env: str
    label: str
    seeds: tuple[int, ...]
    steps: np.ndarray  # [T]
    values: dict[str, np.ndarray]  # field -> [seeds, T]

    def at_budget(self, budget: int, window: int = 0) -> tuple[int, dict[str, np.ndarray]] | None:
        """(step, field -> [seeds]) at the last evaluation at or before ``budget``, where the curve reaches it;
        with ``window`` > 0, each seed's value the mean of its evaluations in (step - window, step] (as the
        returns' ``--compare-window``), NaN where it has none there."""
        i = evaluation_at(self.steps, budget)
        if i is None:
            return None
        step = int(self.steps[i])
        inside = window_mask(self.steps, step, window) if window else self.steps == step
        with warnings.catch_warnings():  # a seed with no counted steps in the window: NaN, left out downstream
            warnings.simplefilter("ignore", RuntimeWarning)
            return step, {f: np.nanmean(v[:, inside], axis=1) for f, v in self.values.items()}


def bias_groups(groups: Sequence[Group]) -> tuple[list[BiasGroup], list[str]]:
    """The groups whose runs recorded the diagnostic, and notes on the seeds of a group that did not."""
    out, notes = [], []
    for g in groups:
        if not g.has_curve:
            continue
        used = [r for r in g.runs if r.seed in g.seeds]
        with_bias = [r for r in used if all(f in r.bias for f in FIELDS)]
        if not with_bias:
            continue
        if len(with_bias) < len(used):
            missing = ", ".join(str(r.seed) for r in used if r not in with_bias)
            notes.append(f"{g.env} / {display(g.label)}: seed(s) {missing} have no bias diagnostic; left out of it")
        values = {f: np.array([r.bias[f][np.searchsorted(r.steps, g.steps)] for r in with_bias]) for f in FIELDS}
        out.append(BiasGroup(g.env, g.label, tuple(r.seed for r in with_bias), g.steps, values))
    return out, notes


def bias_sections(
    bgroups: Sequence[BiasGroup], labels: Sequence[str], envs: Sequence[str], budgets: Sequence[int]
) -> list[Section]:
    """table.md's sections of the bias and the normalised bias at each budget (where some group reaches it)."""
    by_key = {(bg.env, bg.label): bg for bg in bgroups}
    sections = []
    for b in budgets:
        for f, title, what in (
            ("bias", "Estimation bias", "the critics' estimate minus the realised (soft) return"),
            ("bias_norm", "Normalised estimation bias", "the bias over |realised return|"),
        ):
            rows: dict[str, dict[str, Stat | str]] = {}
            for env in envs:
                row: dict[str, Stat | str] = {}
                for lb in labels:
                    bg = by_key.get((env, lb))
                    reading = bg.at_budget(b) if bg is not None else None
                    if bg is None:
                        row[lb] = "no bias diagnostic"
                    elif reading is None:
                        row[lb] = "not reached"
                    else:
                        v = reading[1][f][np.isfinite(reading[1][f])]
                        row[lb] = Stat.of(v, reading[0]) if len(v) else "no steps counted"
                rows[env] = row
            if any(isinstance(c, Stat) for row in rows.values() for c in row.values()):
                sections.append(
                    Section(
                        f"{title} at {fmt_steps(b)} steps",
                        f"At the last evaluation at or before step {b}: {what}, over the bias diagnostic's steps "
                        "(bias.md has every figure, with intervals).",
                        rows,
                        lambda st, b=b: st.step != b,  # type: ignore[misc]
                    )
                )
    return sections


def stat_with_ci(values: np.ndarray, step: int, reps: int, seed: int) -> dict[str, Any]:
    """Mean, S.D. across seeds and the 95% percentile-bootstrap interval of the mean, seeds resampled."""
    finite = values[np.isfinite(values)]
    out: dict[str, Any] = (
        Stat.of(finite, step).to_dict() if len(finite) else {"mean": None, "sd": None, "n": 0, "step": step}
    )
    if len(finite) > 1:
        lo, hi = bootstrap_band(finite[:, None], reps, seed)
        out["ci95"] = [float(lo[0]), float(hi[0])]
    else:
        out["ci95"] = None
    return out


def bias_summary(bg: BiasGroup, budgets: Sequence[int], reps: int, seed: int) -> dict[str, Any]:
    """summary.json's ``bias`` of a group: each field at each budget, and the seed-mean curves."""
    at: dict[str, Any] = {}
    for b in budgets:
        reading = bg.at_budget(b)
        at[str(b)] = (
            None if reading is None else {f: stat_with_ci(v, reading[0], reps, seed) for f, v in reading[1].items()}
        )
    return {
        "seeds": list(bg.seeds),
        "budgets": at,
        "curve": {"steps": bg.steps.tolist(), **{f: np.nanmean(v, axis=0).tolist() for f, v in bg.values.items()}},
    }


@dataclass(frozen=True)
class BiasComparison:
    """A against B on one task at one budget: mean(A) - mean(B) of each diagnostic field with its 95%
    stratified-bootstrap interval, over the seeds of each with a finite value (None: under MIN_SEEDS of one)."""

    env: str
    a: str
    b: str
    budget: int
    step: int  # the evaluation step read (the earlier of the two labels' last at or before the budget)
    seeds: tuple[int, int]  # how many seeds of A and of B the bias itself is over
    diff: dict[str, tuple[float, float, float] | None]  # field -> (point, CI low, CI high)

    def to_dict(self) -> dict[str, Any]:
        out = asdict(self)
        del out["diff"]
        out["mean_difference"] = {f: None if d is None else point_interval(d) for f, d in self.diff.items()}
        return out


def bias_compare(
    bgroups: Sequence[BiasGroup],
    pairs: Sequence[tuple[str, str]],
    budgets: Sequence[int],
    reps: int,
    seed: int,
    window: int = 0,
) -> tuple[list[BiasComparison], list[str]]:
    """The report's ``--compare`` pairs on the diagnostic: every task where both labels recorded it, at every
    budget both reached (``window``: as ``BiasGroup.at_budget``); and notes on the rest. Its generator is its
    own, one for each comparison (as ``compare_values``'), so that no return interval moves and no comparison
    depends on the others."""
    by_key = {(bg.env, bg.label): bg for bg in bgroups}
    out: list[BiasComparison] = []
    notes: list[str] = []

    def read(bg: BiasGroup, budget: int) -> tuple[int, dict[str, np.ndarray]] | None:
        return bg.at_budget(budget, window)

    missing = "no bias diagnostic from"
    for env, a, b, budget, ra, rb in pair_readings(by_key, pairs, budgets, read, "bias", missing, notes):
        diff: dict[str, tuple[float, float, float] | None] = {}
        rng = np.random.default_rng([seed, 2])
        for f in FIELDS:
            xa, xb = ra[1][f][np.isfinite(ra[1][f])], rb[1][f][np.isfinite(rb[1][f])]
            diff[f] = None if min(len(xa), len(xb)) < MIN_SEEDS else mean_difference(xa, xb, reps, rng)
        counts = (int(np.isfinite(ra[1]["bias"]).sum()), int(np.isfinite(rb[1]["bias"]).sum()))
        out.append(BiasComparison(env, a, b, budget, min(ra[0], rb[0]), counts, diff))
    return out, notes


def _compare_markdown(comparisons: Sequence[BiasComparison], notes: Sequence[str], window: int) -> list[str]:
    score = (
        f"each seed's value the mean of its evaluations in (step - {fmt_steps(window)}, step] (`--compare-window`)"
        if window
        else "each seed's value at the step"
    )
    lines = [
        "## Comparisons",
        "",
        f"Each `--compare` pair A:B, {score}: mean(A) - mean(B) of each field with its {LEVEL:.0%} "
        "stratified-bootstrap interval (the seeds of A and of B resampled apart). A bias difference below 0 is A's "
        "critics overestimating less (or underestimating more) than B's; where an interval contains 0, no "
        "difference is shown.",
        "",
        "| task | step | A | B | seeds | " + " | ".join(FIELDS[f] for f in FIELDS) + " |",
        "|---|---|---|---|---|" + "---|" * len(FIELDS),
    ]
    for c in comparisons:
        cells = ["-" if d is None else f"{d[0]:+.2f} [{d[1]:+.2f}, {d[2]:+.2f}]" for d in c.diff.values()]
        lines.append(
            f"| {c.env} | {fmt_steps(c.step)} | {display(c.a)} | {display(c.b)} | {c.seeds[0]} v {c.seeds[1]} | "
            + " | ".join(cells)
            + " |"
        )
    if notes:
        lines += ["", "Notes:", "", *(f"- {n}" for n in notes)]
    return [*lines, ""]


def _cell(s: dict[str, Any], ci: bool) -> str:
    if s["mean"] is None:
        return "-"
    text = f"{s['mean']:.2f}" + ("" if s["sd"] is None else f" ± {s['sd']:.2f}")
    if ci and s["ci95"] is not None:
        text += f" [{s['ci95'][0]:.2f}, {s['ci95'][1]:.2f}]"
    return text


def bias_markdown(
    summaries: Sequence[tuple[BiasGroup, dict[str, Any]]],
    notes: Sequence[str],
    header: Sequence[str],
    comparisons: tuple[Sequence[BiasComparison], Sequence[str]] | None = None,
    window: int = 0,
) -> str:
    """bias.md: per task, label and budget, every field as mean ± S.D. across seeds, the bias and the normalised
    bias with the 95% bootstrap interval of their mean; with ``comparisons`` (``bias_compare``), their section."""
    lines = ["# Estimation bias: the critics' estimate against the realised return", ""]
    lines += [x for line in header for x in (line, "")]
    lines += [
        "Per evaluation, over the diagnostic's steps (--bias-episodes episodes of the policy as it acts in "
        "training; the last steps of a truncated episode dropped): the critics' estimate min_i Q_i(s_t, a_t), the "
        "realised return from t (soft, with its entropy part, for SAC and DP-SAC), the bias (estimate - realised), "
        "the normalised bias (bias / |realised|), the realised entropy part, and the entropy part the critics "
        "imply (estimate - realised reward part). Mean ± S.D. across seeds; [95% percentile-bootstrap interval of "
        "the mean, seeds resampled].",
        "",
    ]
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    budgets = sorted({int(b) for _, s in summaries for b, v in s["budgets"].items() if v is not None})
    cols = list(FIELDS)
    lines += [
        "| task | label | step | seeds | " + " | ".join(FIELDS[f] for f in cols) + " |",
        "|---|---|---|---|" + "---|" * len(cols),
    ]
    for bg, s in summaries:
        for b in budgets:
            reading = s["budgets"].get(str(b))
            if reading is None:
                continue
            step = reading["bias"]["step"]
            cells = [_cell(reading[f], ci=f in ("bias", "bias_norm")) for f in cols]
            lines.append(
                f"| {bg.env} | {display(bg.label)} | {fmt_steps(step)} | {reading['bias']['n']} | "
                + " | ".join(cells)
                + " |"
            )
    lines.append("")
    if comparisons is not None:
        lines += ["", *_compare_markdown(*comparisons, window)]
    return "\n".join(lines)


def task_scales(bgroups: Sequence[BiasGroup]) -> dict[str, float]:
    """Per task, the mean |realised return| over every probe of it (all labels, seeds and evaluations): the one
    scale its bias panels are divided by, so that no evaluation with short episodes and a small return of its own
    dominates them (as dividing each point by its own return does)."""
    out = {}
    for env in sorted({bg.env for bg in bgroups}):
        realised = np.concatenate([np.abs(bg.values["bias_return"]).ravel() for bg in bgroups if bg.env == env])
        realised = realised[np.isfinite(realised)]
        out[env] = float(realised.mean()) if len(realised) and realised.mean() > 0 else float("nan")
    return out


def plot_bias(bgroups: Sequence[BiasGroup], stem: Path, colour: dict[str, str]) -> list[Path]:
    """A column per task: at the top, each label's mean estimate (solid) and mean realised return (dashed)
    through training; below it, its mean bias divided by the task's scale (``task_scales``), min to max over
    seeds shaded; at the bottom, the entropy part, realised (dashed) and implied (solid), on the same scale."""
    from dpsac.report.figures import _figure, _save, _steps_axis

    envs = sorted({bg.env for bg in bgroups})
    scales = task_scales(bgroups)
    fig = _figure(figsize=(4.4 * len(envs), 9.0), layout="constrained")
    axes = np.asarray(fig.subplots(3, len(envs), squeeze=False))
    for j, env in enumerate(envs):
        top, middle, bottom = axes[0, j], axes[1, j], axes[2, j]
        for bg in (bg for bg in bgroups if bg.env == env):
            c, name = colour[bg.label], f"{display(bg.label)} (n={len(bg.seeds)})"
            top.plot(bg.steps, np.nanmean(bg.values["bias_q_min"], axis=0), color=c, linewidth=1.6, label=name)
            top.plot(bg.steps, np.nanmean(bg.values["bias_return"], axis=0), color=c, linewidth=1.2, linestyle="--")
            scaled = bg.values["bias"] / scales[env]
            if np.isfinite(scaled).any():
                middle.fill_between(bg.steps, np.nanmin(scaled, 0), np.nanmax(scaled, 0), color=c, alpha=0.18, lw=0)
                middle.plot(bg.steps, np.nanmean(scaled, axis=0), color=c, linewidth=1.6, label=name)
            implied = np.nanmean(bg.values["bias_implied_entropy"], axis=0) / scales[env]
            bottom.plot(bg.steps, implied, color=c, linewidth=1.6, label=name)
            realised = np.nanmean(bg.values["bias_entropy"], axis=0) / scales[env]
            bottom.plot(bg.steps, realised, color=c, linewidth=1.2, linestyle="--")
        top.set_title(env)
        top.set_ylabel("value (solid: estimate, dashed: realised)")
        middle.set_ylabel(f"bias / {scales[env]:.0f}")
        bottom.set_ylabel(f"entropy part / {scales[env]:.0f}\n(solid: implied, dashed: realised)")
        for ax in (middle, bottom):
            ax.axhline(0.0, color="grey", linewidth=1, linestyle=":")
        for ax in (top, middle, bottom):
            ax.set_xlabel("environment steps")
            _steps_axis(ax)
            ax.grid(alpha=0.3)
        top.legend(fontsize="small", loc="upper left")
    fig.suptitle(
        "the critics' estimate min_i Q_i(s, a) against the realised (soft) return; below, divided by the task's mean "
        "|realised return|; mean over seeds, shaded: min to max",
        fontsize="small",
    )
    return _save(fig, stem)
