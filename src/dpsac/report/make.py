"""``make_report``: every file of a report written from the run directories, and taken back where it fails."""

from __future__ import annotations

import contextlib
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from dpsac.config import ConfigError
from dpsac.report.aggregate import aggregate
from dpsac.report.bias_panels import (
    BiasGroup,
    bias_compare,
    bias_groups,
    bias_markdown,
    bias_sections,
    bias_summary,
    plot_bias,
    task_scales,
)
from dpsac.report.compare import compare, compare_markdown
from dpsac.report.figures import colours, plot_aggregate, plot_curves
from dpsac.report.header import page_header
from dpsac.report.load import load_runs, read_provenance
from dpsac.report.options import ReportOptions
from dpsac.report.stats import bootstrap_band, make_groups, missing_seed_notes
from dpsac.report.summary import group_summary, json_safe, run_summary
from dpsac.report.tables import aggregate_markdown, latex, markdown, table_sections
from dpsac.runs.files import WriteError, atomic_write_json, atomic_write_text, check_output_dir


def require_extras() -> None:
    """matplotlib and rliable are the optional extra ``report``: say how to get them, before anything is written."""
    try:
        import matplotlib  # noqa: F401
        import rliable  # noqa: F401
    except ImportError as e:
        raise ConfigError(f"dpsac report needs matplotlib and rliable ({e}): pip install 'dpsac[report]'") from None


def _write_bias(
    out: Path,
    bgroups: Sequence[BiasGroup],
    notes: Sequence[str],
    header: Sequence[str],
    comparisons: tuple[Any, list[str]],
    labels: Sequence[str],
    options: ReportOptions,
) -> tuple[dict[tuple[str, str], dict[str, Any]], list[str]]:
    """bias.md and bias.png/.pdf, where some runs recorded the diagnostic: each group's bias summary, and the
    files written."""
    if not bgroups:
        return {}, []
    biases = {(bg.env, bg.label): bias_summary(bg, options.budgets, options.reps, options.seed) for bg in bgroups}
    atomic_write_text(
        out / "bias.md",
        bias_markdown(
            [(bg, biases[(bg.env, bg.label)]) for bg in bgroups],
            notes,
            header,
            comparisons if options.compare else None,
            options.compare_window,
        ),
    )
    figures = plot_bias(bgroups, out / "bias", colours(labels)) if options.figures else []
    return biases, ["bias.md", *(p.name for p in figures)]


def make_report(runs_dir: str | Path, out: str | Path, options: ReportOptions | None = None) -> dict[str, Any]:
    """Write the report's files into ``out`` and return summary.json's content.

    What ``dpsac report`` does. It reads run directories alone (config.json, status.json, eval.csv,
    error.txt), never the agents or JAX, and writes: ``curves.png``/``.pdf`` (the paper's Figure 4),
    ``table.md``/``.tex`` (its Table 2, with both readings of "max evaluation reward"), ``aggregate.md``/
    ``.png``/``.pdf`` (rliable over tasks on normalised scores), ``compare.md`` (with ``options.compare``)
    and ``summary.json`` (every number, and each curve). Unfinished, missing or unequal runs are never
    averaged silently: each is listed in the notes of ``table.md``.

    Args:
        runs_dir: the root of the run directories, ``<runs_dir>/<env>/<label>/seed_<k>/`` (a sweep's
            ``--out``).
        out: the directory to write into; made if missing.
        options: what to compute beyond the defaults.

    Returns:
        The content of ``summary.json``.

    Raises:
        ConfigError: a bad option, no run directories under ``runs_dir``, ``out`` not a writable directory
            (or in none), or the ``report`` extra not installed (``pip install 'dpsac[report]'``); before
            anything is written. Also a file that cannot be written on the way (a full disk), naming it; a
            directory the report made is taken back where it is still empty.
    """
    options = options or ReportOptions()
    options.validate()
    require_extras()
    out = Path(out)
    check_output_dir(out, "out")
    made = [p for p in (out, *out.parents) if not p.exists()]  # deepest first: what a failed report takes back
    try:
        return _write_report(runs_dir, out, options)
    except BaseException as e:
        for p in made:
            with contextlib.suppress(OSError):
                p.rmdir()  # only where it is still empty: what was written stays
        if isinstance(e, WriteError):  # a disk that fills on the way: one line, as for an output refused above
            raise ConfigError(str(e)) from e
        raise


def _write_report(runs_dir: str | Path, out: Path, options: ReportOptions) -> dict[str, Any]:
    all_runs = load_runs(runs_dir)
    groups = make_groups(all_runs)
    notes = [n for g in groups for n in g.notes] + missing_seed_notes(groups)
    provenance = read_provenance(runs_dir, all_runs)
    header = page_header(runs_dir, all_runs, groups, provenance)
    agg, agg_notes = aggregate(
        groups, options.random_scores, options.reference_scores, options.reps, options.seed, options.compare_window
    )

    out.mkdir(parents=True, exist_ok=True)
    bands = (
        {(g.env, g.label): bootstrap_band(g.values, options.reps, options.seed) for g in groups if g.has_curve}
        if options.bootstrap_band
        else None
    )
    files = [p.name for p in plot_curves(groups, out / "curves", bands)] if options.figures else []
    labels, sections = table_sections(groups, options.budgets)
    bgroups, bias_notes = bias_groups(groups)
    sections += bias_sections(bgroups, labels, sorted({g.env for g in groups}), options.budgets)
    notes += bias_notes
    atomic_write_text(out / "table.md", markdown(labels, sections, header, notes))
    atomic_write_text(out / "table.tex", latex(labels, sections))
    atomic_write_text(out / "aggregate.md", aggregate_markdown(agg, agg_notes, header))
    files += ["table.md", "table.tex", "aggregate.md"]
    bias_comparisons, bias_compare_notes = bias_compare(
        bgroups, options.compare, options.budgets, options.reps, options.seed, options.compare_window
    )
    biases, bias_files = _write_bias(
        out, bgroups, bias_notes, header, (bias_comparisons, bias_compare_notes), labels, options
    )
    files += bias_files
    comparisons, compare_notes = compare(
        groups, options.compare, options.budgets, options.reps, options.seed, options.compare_window
    )
    if options.compare:
        text = compare_markdown(comparisons, compare_notes, header, options.compare_window)
        atomic_write_text(out / "compare.md", text)
        files.append("compare.md")
    if agg is not None and options.figures:
        files += [p.name for p in plot_aggregate(agg, out / "aggregate")]
    summary = json_safe(
        {
            "runs_dir": str(runs_dir),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "sd": "sample standard deviation across seeds (ddof=1); null for one seed",
            "options": options.to_dict(),
            "runs": [run_summary(r) for r in all_runs],
            "groups": [
                group_summary(
                    g, options.budgets, bands.get((g.env, g.label)) if bands else None, biases.get((g.env, g.label))
                )
                for g in groups
            ],
            "provenance": provenance,
            "notes": notes,
            "aggregate": agg.to_dict() if agg else None,
            "aggregate_notes": agg_notes,
            "comparisons": [c.to_dict() for c in comparisons],
            "compare_notes": compare_notes,
            "bias_scales": task_scales(bgroups),
            "bias_comparisons": [c.to_dict() for c in bias_comparisons],
            "bias_compare_notes": bias_compare_notes,
            "files": [*files, "summary.json"],
        }
    )
    atomic_write_json(out / "summary.json", summary)
    return summary
