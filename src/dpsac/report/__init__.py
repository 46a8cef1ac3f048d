"""`dpsac report RUNS --out DIR`: Figure 4, Table 2 and aggregate statistics from run directories alone.

It reads files (config.json, status.json, eval.csv, error.txt) and never imports the agents or JAX, so a report
can be made anywhere the run directories are. It writes:

  curves.png, curves.pdf        Figure 4: a panel per task, a curve per label (mean, min-max shaded)
  table.md, table.tex           Table 2: both readings of max evaluation reward, final return, fixed budgets
  aggregate.md, aggregate.png/.pdf   rliable: IQM, median, mean, optimality gap, probability of improvement,
                                performance profiles, on normalised scores
  compare.md                    with --compare A:B: A against B on each task at each budget (report/compare.py)
  bias.md, bias.png/.pdf        with runs of --bias-episodes: the critics' estimate against the realised return
                                through training and at each budget (report/bias_panels.py); its budgets in
                                table.md too; with --compare A:B, each field's A - B with its interval
  summary.json                  every number of the tables and curves, for other tools

Unfinished, missing or unequal runs are never averaged silently: each is listed in the notes of table.md.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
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
from dpsac.report.load import RunData, load_runs, read_provenance
from dpsac.report.stats import Group, bootstrap_band, display, make_groups, missing_seed_notes
from dpsac.report.tables import aggregate_markdown, latex, markdown, table_sections
from dpsac.runs.files import WriteError, atomic_write_json, atomic_write_text, check_output_dir

DEFAULT_BUDGETS = (100_000, 300_000, 1_000_000)


@dataclass(frozen=True)
class ReportOptions:
    """What ``make_report`` computes beyond its defaults; each field is an option of ``dpsac report``.

    Attributes:
        bootstrap_band: shade the 95% bootstrap CI of each curve's mean too, beside the min-max band
            (``--bootstrap-band``).
        reps: bootstrap resamples, for the curves' bands, for rliable's intervals and for ``compare``.
        budgets: the steps at which the tables read each label's return (``--budgets``), where reached.
        random_scores: per task (by id or name), the return of a random policy, for the normalised
            aggregate scores (``--random-score``); by default D4RL's for Ant, HalfCheetah, Hopper, Walker2d.
        reference_scores: per task, the return that scores 1 (``--reference-score``); by default D4RL's
            expert returns.
        seed: the seed of every bootstrap, so that a report is reproducible.
        compare: (A, B) label pairs to compare on each task at each budget, into ``compare.md``
            (``--compare A:B``).
        compare_window: where > 0, each seed's score in ``compare.md`` is the mean of its evaluations in
            (budget - compare_window, budget] instead of the one at the budget (``--compare-window``).
        figures: draw curves, aggregate and bias as PNG and PDF; False writes the tables and summary.json
            alone, with every number the same (``--no-figures``).
    """

    bootstrap_band: bool = False  # shade the 95% bootstrap CI of each curve's mean too
    reps: int = 2000  # bootstrap resamples, for the curves' bands and for rliable
    budgets: tuple[int, ...] = DEFAULT_BUDGETS
    random_scores: Mapping[str, float] = field(default_factory=dict)  # by task id or name
    reference_scores: Mapping[str, float] = field(default_factory=dict)
    seed: int = 0  # of the bootstraps, so that a report is reproducible
    compare: tuple[tuple[str, str], ...] = ()  # (A, B) label pairs for compare.md
    compare_window: int = 0  # steps: compare.md's scores averaged over the evaluations in (budget - window, budget]
    figures: bool = True  # the PNG and PDF figures; the numbers are the same without them

    def to_dict(self) -> dict[str, Any]:
        """What summary.json records of the options (the scores given are in its aggregate's normalisers)."""
        return {
            "bootstrap_band": self.bootstrap_band,
            "reps": self.reps,
            "budgets": list(self.budgets),
            "seed": self.seed,
            "compare": [list(p) for p in self.compare],
            "compare_window": self.compare_window,
            "figures": self.figures,
        }

    def validate(self) -> None:
        if not isinstance(self.reps, int) or self.reps < 1:
            raise ConfigError(f"bootstrap_reps={self.reps!r} is invalid: must be a positive integer")
        if not isinstance(self.compare_window, int) or self.compare_window < 0:
            raise ConfigError(
                f"compare_window={self.compare_window!r} is invalid: must be 0 (off) or a positive number of steps"
            )
        for b in self.budgets:
            if not isinstance(b, int) or b <= 0:
                raise ConfigError(f"budget={b!r} is invalid: must be a positive number of steps")
        for name, table in (("random", self.random_scores), ("reference", self.reference_scores)):
            for env, v in table.items():
                if not math.isfinite(v):
                    raise ConfigError(f"{name} score {env}={v!r} is invalid: must be a finite number")


def parse_scores(kind: str, items: Sequence[str]) -> dict[str, float]:
    """``ENV=RETURN`` items (``--random-score Hopper-v5=-20``) as a mapping; ConfigError for a bad one."""
    out: dict[str, float] = {}
    for item in items:
        env, sep, text = item.rpartition("=")
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not sep or not env or not math.isfinite(value):
            raise ConfigError(f"{kind} score {item!r} is invalid: must be ENV=RETURN, e.g. Hopper-v5=3234.3")
        out[env] = value
    return out


def shown_path(text: str) -> str:
    """A path as a page shows it: relative inside the working directory, ``~/...`` under the home directory
    (a report's pages are often committed, and should name no one's home), otherwise as it is."""
    path = Path(text)
    if not path.is_absolute():
        return text
    for base, shown in ((Path.cwd(), ""), (Path.home(), "~/")):
        if path.is_relative_to(base) and path != base:
            return shown + str(path.relative_to(base))
    return text


def provenance_lines(p: Mapping[str, Any]) -> list[str]:
    """The provenance as Markdown lines: enough to say how the numbers were made and rerun them."""
    lines = [
        f"Made by dpsac {', '.join(p['dpsac_versions']) or '?'} at commit(s) "
        + (", ".join(f"`{c}`" for c in p["git_commits"]) or "unknown")
        + f", on {'; '.join(p['machines']) or 'unknown hardware'}; the runs trained for "
        f"{p['train_time_s'] / 60:.1f} min in all (one core each, without evaluations and compiles).",
        *(f"**Warning**: {w}." for w in p["warnings"]),
    ]
    for s in p["sweeps"]:
        argv = s["argv"] or []
        command = " ".join(["dpsac", *map(shown_path, argv[1:])]) if argv else "?"
        took = (
            "no end recorded: still running, or killed"
            if s["wall_s"] is None
            else f"{s['wall_s'] / 60:.1f} min wall time"
        )
        lines.append(f"Sweep {s['id']} ({took}): `{command}`")
    return lines


def _json_safe(x: Any) -> Any:
    """NaN and infinities are not JSON: they become null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): _json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_json_safe(v) for v in x]
    return x


def _group_summary(
    g: Group, budgets: Sequence[int], band: tuple[Any, Any] | None, bias: dict[str, Any] | None = None
) -> dict[str, Any]:
    out: dict[str, Any] = {
        "env": g.env,
        "label": g.label,
        "display": display(g.label),
        "algo": g.runs[0].algo,
        "seeds": list(g.seeds),
        "n": g.n,
        "complete": g.complete,
        "notes": list(g.notes),
    }
    if not g.has_curve:
        return out
    out.update(
        {
            "peak_of_mean": g.peak_of_mean().to_dict(),
            "mean_of_peaks": g.mean_of_peaks().to_dict(),
            "final": g.final().to_dict(),
            "budgets": {str(b): (s.to_dict() if (s := g.at_budget(b)) else None) for b in budgets},
            "curve": {
                "steps": g.steps.tolist(),
                "mean": g.values.mean(axis=0).tolist(),
                "min": g.values.min(axis=0).tolist(),
                "max": g.values.max(axis=0).tolist(),
                "per_seed": {str(s): g.values[i].tolist() for i, s in enumerate(g.seeds)},
                **({"ci95_low": band[0].tolist(), "ci95_high": band[1].tolist()} if band else {}),
            },
            **({"bias": bias} if bias is not None else {}),
        }
    )
    return out


def _run_summary(r: RunData) -> dict[str, Any]:
    return {
        "env": r.env,
        "label": r.label,
        "algo": r.algo,
        "seed": r.seed,
        "state": r.state,
        "step": r.step,
        "total_steps": r.total_steps,
        "evaluations": len(r.steps),
        "path": str(r.path),
    }


def require_extras() -> None:
    """matplotlib and rliable are the optional extra ``report``: say how to get them, before anything is written."""
    try:
        import matplotlib  # noqa: F401
        import rliable  # noqa: F401
    except ImportError as e:
        raise ConfigError(f"dpsac report needs matplotlib and rliable ({e}): pip install 'dpsac[report]'") from None


def _header(runs_dir: str | Path, all_runs: Sequence[RunData], groups: Sequence[Group], provenance: Any) -> list[str]:
    """The lines every page of the report opens with: what it was made from, and how."""
    states = {s: sum(r.state == s for r in all_runs) for s in sorted({r.state for r in all_runs})}
    return [
        f"From `{shown_path(str(runs_dir))}`, {time.strftime('%Y-%m-%d %H:%M')}: {len(all_runs)} runs ("
        + ", ".join(f"{n} {s}" for s, n in states.items())
        + f"), {len({g.env for g in groups})} task(s), labels: "
        + ", ".join(dict.fromkeys(display(g.label) for g in groups))
        + ".",
        "Each evaluation is the mean return of the run's deterministic evaluation episodes (eval.csv).",
        *provenance_lines(provenance),
    ]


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
    header = _header(runs_dir, all_runs, groups, provenance)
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
    summary = _json_safe(
        {
            "runs_dir": str(runs_dir),
            "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            "sd": "sample standard deviation across seeds (ddof=1); null for one seed",
            "options": options.to_dict(),
            "runs": [_run_summary(r) for r in all_runs],
            "groups": [
                _group_summary(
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


__all__ = ["DEFAULT_BUDGETS", "ReportOptions", "make_report", "parse_scores"]
