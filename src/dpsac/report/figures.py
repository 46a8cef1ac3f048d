"""Figure 4 (learning curves) and the aggregate statistics' plot, as PNG and PDF.

Figures are drawn on ``matplotlib.figure.Figure`` objects and saved by the Agg (PNG) and PDF canvases
directly: no pyplot, so no global figure state and no display needed.
"""

from __future__ import annotations

import io
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpsac.report.aggregate import METRICS, Aggregate
from dpsac.report.stats import Group, display, fmt_steps
from dpsac.runs.files import atomic_write_bytes

# The paper's Figure 4: SAC blue, TD3 green, DP-SAC purple (matplotlib's tab10 shades of those)
PAPER_COLOURS = {"sac": "#1f77b4", "td3": "#2ca02c", "dpsac": "#9467bd"}
OTHER_COLOURS = ("#ff7f0e", "#d62728", "#8c564b", "#e377c2", "#7f7f7f", "#bcbd22", "#17becf")


def colours(labels: Sequence[str]) -> dict[str, str]:
    """The paper's colour for its three algorithms, the rest of tab10 in turn for other labels."""
    others = iter(OTHER_COLOURS * (1 + len(labels) // len(OTHER_COLOURS)))
    return {lb: PAPER_COLOURS[lb] if lb in PAPER_COLOURS else next(others) for lb in labels}


def _figure(**kwargs: Any) -> Any:
    from matplotlib.figure import Figure

    return Figure(**kwargs)


def _save(fig: Any, stem: Path) -> list[Path]:
    paths = [stem.with_suffix(".png"), stem.with_suffix(".pdf")]
    # the constrained layout already fits the figure: a tight bounding box would lay it out a second time
    for path, dpi in zip(paths, (150, "figure"), strict=True):
        buffer = io.BytesIO()
        fig.savefig(buffer, format=path.suffix[1:], dpi=dpi)
        atomic_write_bytes(path, buffer.getvalue())  # whole or not there, as the report's tables
    return paths


def _steps_axis(ax: Any) -> None:
    from matplotlib.ticker import FuncFormatter

    ax.xaxis.set_major_formatter(FuncFormatter(lambda x, _: fmt_steps(x)))


def plot_curves(
    groups: Sequence[Group], stem: Path, bands: dict[tuple[str, str], tuple[np.ndarray, np.ndarray]] | None = None
) -> list[Path]:
    """One panel per task, one curve per label: mean over seeds, min-max over seeds shaded, and where ``bands``
    has the group, its 95% bootstrap CI of the mean shaded darker. The legend gives each curve's seeds."""
    groups = [g for g in groups if g.has_curve]
    envs = sorted({g.env for g in groups})
    cols = min(4, max(1, len(envs)))
    rows = math.ceil(len(envs) / cols) if envs else 1
    fig = _figure(figsize=(4.2 * cols, 3.4 * rows), layout="constrained")
    axes = np.atleast_1d(fig.subplots(rows, cols, squeeze=False)).ravel()
    colour = colours(list(dict.fromkeys(g.label for g in groups)))
    for ax, env in zip(axes, envs, strict=False):
        for g in (g for g in groups if g.env == env):
            c = colour[g.label]
            ax.fill_between(g.steps, g.values.min(axis=0), g.values.max(axis=0), color=c, alpha=0.18, linewidth=0)
            if bands and (g.env, g.label) in bands:
                lo, hi = bands[(g.env, g.label)]
                ax.fill_between(g.steps, lo, hi, color=c, alpha=0.35, linewidth=0)
            unfinished = sum(not r.finished for r in g.runs if r.seed in g.seeds)
            extra = f", {unfinished} unfinished" if unfinished else ""
            ax.plot(
                g.steps, g.values.mean(axis=0), color=c, linewidth=1.6, label=f"{display(g.label)} (n={g.n}{extra})"
            )
        ax.set_title(env)
        ax.set_xlabel("environment steps")
        ax.set_ylabel("average return")
        _steps_axis(ax)
        ax.grid(alpha=0.3)
        ax.legend(fontsize="small", loc="upper left")
    for ax in axes[len(envs) :]:
        ax.set_visible(False)
    shading = "mean over seeds; shaded: min to max over seeds" + ("; darker: 95% bootstrap CI" if bands else "")
    fig.suptitle(shading, fontsize="small")
    return _save(fig, stem)


def plot_aggregate(agg: Aggregate, stem: Path) -> list[Path]:
    """Top: the four aggregate metrics with their 95% CIs. Bottom: performance profiles, probability of improvement."""
    colour = colours(agg.labels)
    fig = _figure(figsize=(14, 7.5), layout="constrained")
    # two sub-figures, so that the long labels of the bottom row do not shift the columns of the top row
    top, bottom = fig.subfigures(2, 1, height_ratios=[1, 1.3])
    ypos = np.arange(len(agg.labels))[::-1]
    for i, (ax, m) in enumerate(zip(top.subplots(1, len(METRICS)), METRICS, strict=True)):
        for y, lb in zip(ypos, agg.labels, strict=True):
            lo, hi = agg.ci[lb][m]
            ax.barh(y, hi - lo, left=lo, height=0.6, color=colour[lb], alpha=0.75)
            ax.plot([agg.point[lb][m]] * 2, [y - 0.3, y + 0.3], color="black", linewidth=1.5)
            ax.plot(agg.point[lb][m], y, "o", color=colour[lb], markeredgecolor="black")
        ax.set_yticks(ypos, [display(lb) for lb in agg.labels] if i == 0 else [])
        ax.set_title(m + (" (lower is better)" if m == "Optimality gap" else ""))
        ax.set_xlabel("normalised score")
        ax.use_sticky_edges = False  # bars pin the limits to their ends; a margin keeps a point off the frame
        ax.margins(x=0.15)
        ax.grid(axis="x", alpha=0.3)
    profile_ax, poi_ax = bottom.subplots(1, 2)
    ax = profile_ax
    for lb in agg.labels:
        ax.plot(agg.taus, agg.profiles[lb], color=colour[lb], label=display(lb), linewidth=1.6)
        ax.fill_between(agg.taus, agg.profile_cis[lb][0], agg.profile_cis[lb][1], color=colour[lb], alpha=0.2)
    ax.set_xlabel(r"normalised score $\tau$")
    ax.set_ylabel(r"fraction of runs with score > $\tau$")
    ax.set_title("performance profiles (95% CIs)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize="small")
    ax = poi_ax
    pairs = list(agg.improvement)
    for y, (x_lb, y_lb) in zip(np.arange(len(pairs))[::-1], pairs, strict=True):
        p, lo, hi = agg.improvement[(x_lb, y_lb)]
        ax.barh(y, hi - lo, left=lo, height=0.6, color=colour[x_lb], alpha=0.75)
        ax.plot([p, p], [y - 0.3, y + 0.3], color="black", linewidth=1.5)
        ax.plot(p, y, "o", color=colour[x_lb], markeredgecolor="black")
    ax.set_yticks(np.arange(len(pairs))[::-1], [f"P({display(x)} > {display(y)})" for x, y in pairs])
    ax.axvline(0.5, color="grey", linestyle="--", linewidth=1)
    ax.set_xlim(-0.03, 1.03)
    ax.set_title("probability of improvement (95% CIs)")
    ax.grid(axis="x", alpha=0.3)
    tasks = ", ".join(f"{t} @ {fmt_steps(agg.steps[t])}" for t in agg.tasks)
    fig.suptitle(f"stratified bootstrap, {agg.reps} resamples; tasks: {tasks}", fontsize="small")
    return _save(fig, stem)
