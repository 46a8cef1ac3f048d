"""Table 2 and the aggregate statistics as Markdown and LaTeX, both written from the same sections."""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

from dpsac.report.aggregate import METRICS, Aggregate
from dpsac.report.stats import Group, Stat, display, fmt_steps

SD_NOTE = "S.D. is the sample standard deviation across seeds (n - 1 in the denominator)"


@dataclass(frozen=True)
class Section:
    """One table: a row per task, a column per label; a cell is a Stat, or a word for why there is none."""

    title: str
    description: str
    rows: dict[str, dict[str, Stat | str]]
    show_step: Callable[[Stat], bool]


def table_sections(groups: Sequence[Group], budgets: Sequence[int]) -> tuple[list[str], list[Section]]:
    """The labels (columns) and the sections of Table 2."""
    labels = list(dict.fromkeys(g.label for g in groups))
    envs = sorted({g.env for g in groups})
    by_key = {(g.env, g.label): g for g in groups}

    def section(
        title: str, description: str, read: Callable[[Group], Stat | None], show_step: Callable[[Stat], bool]
    ) -> Section:
        rows: dict[str, dict[str, Stat | str]] = {}
        for env in envs:
            row: dict[str, Stat | str] = {}
            for lb in labels:
                g = by_key.get((env, lb))
                if g is None:
                    row[lb] = "no runs"
                elif not g.has_curve:
                    row[lb] = "no evaluation"
                else:
                    row[lb] = read(g) or "not reached"
            rows[env] = row
        return Section(title, description, rows, show_step)

    def always(s: Stat) -> bool:
        return True

    sections = [
        section(
            "Max evaluation reward, reading 1: peak of the seed-mean curve",
            "The highest point of the mean-over-seeds curve, ± the S.D. across seeds at that step, @ the step.",
            Group.peak_of_mean,
            always,
        ),
        section(
            "Max evaluation reward, reading 2: mean over seeds of each seed's peak",
            "Each seed's highest evaluation, averaged over seeds, ± the S.D. of those peaks.",
            Group.mean_of_peaks,
            lambda s: False,
        ),
        section(
            "Final return",
            "The last evaluation common to all seeds of the curve, @ its step.",
            Group.final,
            always,
        ),
    ]
    for b in budgets:
        s = section(
            f"Return at {fmt_steps(b)} steps",
            f"The last common evaluation at or before step {b} (@ its step where that is earlier); "
            f"'not reached' where some seed has not got to step {b}.",
            lambda g, b=b: g.at_budget(b),  # type: ignore[misc]
            lambda st, b=b: st.step != b,  # type: ignore[misc]
        )
        if any(isinstance(c, Stat) for row in s.rows.values() for c in row.values()):
            sections.append(s)  # a budget no curve reached gets no table
    return labels, sections


def _paragraphs(lines: Sequence[str]) -> list[str]:
    return [x for line in lines for x in (line, "")]


def _cell_md(c: Stat | str, show_step: Callable[[Stat], bool]) -> str:
    if isinstance(c, str):
        return c
    sd = "" if math.isnan(c.sd) else f" ± {c.sd:.2f}"
    step = f", @{fmt_steps(c.step)}" if c.step is not None and show_step(c) else ""
    return f"{c.mean:.2f}{sd} (n={c.n}{step})"


def markdown(labels: Sequence[str], sections: Sequence[Section], header: Sequence[str], notes: Sequence[str]) -> str:
    lines = ["# Table 2: evaluation returns", "", *_paragraphs(header), SD_NOTE + ".", ""]
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    for s in sections:
        lines += [f"## {s.title}", "", s.description, ""]
        lines.append("| task | " + " | ".join(display(lb) for lb in labels) + " |")
        lines.append("|---|" + "---|" * len(labels))
        for env, row in s.rows.items():
            cells = [_cell_md(row[lb], s.show_step) for lb in labels]
            lines.append(f"| {env} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _tex_escape(text: str) -> str:
    for a, b in (("\\", r"\textbackslash{}"), ("&", r"\&"), ("%", r"\%"), ("$", r"\$"), ("#", r"\#"), ("_", r"\_")):
        text = text.replace(a, b)
    return text.replace("~", r"\textasciitilde{}").replace("^", r"\textasciicircum{}")


def _cell_tex(c: Stat | str, show_step: Callable[[Stat], bool]) -> str:
    if isinstance(c, str):
        return r"\textit{" + _tex_escape(c) + "}"
    sd = "" if math.isnan(c.sd) else rf" \pm {c.sd:.2f}"
    step = f", @{fmt_steps(c.step)}" if c.step is not None and show_step(c) else ""
    return f"${c.mean:.2f}{sd}$ ($n={c.n}${step})"


def latex(labels: Sequence[str], sections: Sequence[Section]) -> str:
    """One booktabs table per section."""
    out = [f"% dpsac report: Table 2. {SD_NOTE}. Needs \\usepackage{{booktabs}}.", ""]
    for s in sections:
        out += [
            r"\begin{table}[t]",
            r"\centering",
            r"\begin{tabular}{l" + "c" * len(labels) + "}",
            r"\toprule",
            "task & " + " & ".join(_tex_escape(display(lb)) for lb in labels) + r" \\",
            r"\midrule",
        ]
        for env, row in s.rows.items():
            cells = [_cell_tex(row[lb], s.show_step) for lb in labels]
            out.append(_tex_escape(env) + " & " + " & ".join(cells) + r" \\")
        out += [
            r"\bottomrule",
            r"\end{tabular}",
            r"\caption{" + _tex_escape(s.title) + ". " + _tex_escape(s.description) + "}",
            r"\end{table}",
            "",
        ]
    return "\n".join(out)


def aggregate_markdown(agg: Aggregate | None, notes: Sequence[str], header: Sequence[str]) -> str:
    lines = ["# Aggregate statistics over tasks (rliable)", "", *_paragraphs(header)]
    if notes:
        lines += ["## Notes", "", *[f"- {n}" for n in notes], ""]
    if agg is None:
        return "\n".join([*lines, "No aggregate statistics: see the notes.", ""])
    lines += [
        "Scores are normalised per task, (return - random) / (reference - random), and read at one step per task"
        + (f" as the mean of each run's evaluations in (step - {fmt_steps(agg.window)}, step]:" if agg.window else ":"),
        "",
        "| task | step | random | reference | source |",
        "|---|---|---|---|---|",
        *[
            f"| {t} | {agg.steps[t]} | {agg.normalisers[t].random:g} | {agg.normalisers[t].reference:g} | "
            f"{agg.normalisers[t].source} |"
            for t in agg.tasks
        ],
        "",
        f"Point estimates with stratified-bootstrap 95% CIs ({agg.reps} resamples); runs = seeds x tasks.",
        "",
        "| label | runs | " + " | ".join(METRICS) + " |",
        "|---|---|" + "---|" * len(METRICS),
    ]
    for lb in agg.labels:
        cells = [f"{agg.point[lb][m]:.3f} [{agg.ci[lb][m][0]:.3f}, {agg.ci[lb][m][1]:.3f}]" for m in METRICS]
        n = f"{len(agg.seeds[lb])} x {len(agg.tasks)}"
        lines.append(f"| {display(lb)} | {n} | " + " | ".join(cells) + " |")
    lines += ["", "Optimality gap: lower is better (the mean shortfall below a normalised score of 1).", ""]
    if agg.improvement:
        lines += [
            "## Probability of improvement",
            "",
            "P(X > Y): the chance that a run of X beats a run of Y on a task, averaged over tasks, with 95% CIs.",
            "",
            "| X | Y | P(X > Y) | 95% CI |",
            "|---|---|---|---|",
        ]
        for (x, y), (p, lo, hi) in agg.improvement.items():
            lines.append(f"| {display(x)} | {display(y)} | {p:.3f} | [{lo:.3f}, {hi:.3f}] |")
        lines.append("")
    lines += [
        "## Performance profiles",
        "",
        "The fraction of runs whose normalised score exceeds each threshold tau, with 95% CIs: in aggregate.png/pdf,",
        "and as numbers in summary.json.",
        "",
    ]
    return "\n".join(lines)
