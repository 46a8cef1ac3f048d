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

from dpsac.report.header import provenance_lines, shown_path
from dpsac.report.make import make_report, require_extras
from dpsac.report.options import DEFAULT_BUDGETS, ReportOptions, parse_scores

__all__ = [
    "DEFAULT_BUDGETS",
    "ReportOptions",
    "make_report",
    "parse_scores",
    "provenance_lines",
    "require_extras",
    "shown_path",
]
