"""Whether two runs trained the same digits: every row of one's eval.csv and progress.csv, in its columns but for
the clocks, found unchanged in the other's (which may log more columns, such as the bias diagnostic's, and hold
more rows, such as those a resume adds)."""

from __future__ import annotations

from pathlib import Path

from dpsac.report.load import read_table

CLOCKS = {"eval.csv": ("wall_time",), "progress.csv": ("wall_time", "sps")}  # the columns that may differ


def _rows(path: Path, clocks: tuple[str, ...]) -> dict[str, dict[str, str]]:
    """Each row by its step, less the clocks; a damaged file is a ConfigError naming it."""
    table = read_table(path, ("step",))
    keep = [(i, c) for i, c in enumerate(table.header) if c not in clocks]
    step = table.header.index("step")
    # an open last line cut short is a row being written: not a record yet
    whole = [cells for _, cells in table.rows if len(cells) == len(table.header)]
    return {cells[step]: {c: cells[i] for i, c in keep} for cells in whole}


def first_difference(record: Path, other: Path) -> str | None:
    """Where ``other``'s records first part from ``record``'s, as "its eval.csv differs at step 5000
    (return_mean)"; None where every row of ``record``'s is in ``other``'s. A file ``record`` lacks is not
    compared (progress.csv: records kept before it was)."""
    for name, clocks in CLOCKS.items():
        if not (record / name).exists():
            continue
        if not (other / name).exists():
            return f"it has no {name}"
        old, new = _rows(record / name, clocks), _rows(other / name, clocks)
        for step, row in old.items():
            if step not in new:
                return f"its {name} differs at step {step} (no such row)"
            differ = sorted(k for k, v in row.items() if new[step].get(k) != v)
            if differ:
                return f"its {name} differs at step {step} ({', '.join(differ[:4])})"
    return None
