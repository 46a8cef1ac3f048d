"""Whether two runs trained the same digits: every row of one's eval.csv and progress.csv, in its columns but for
the clocks, found unchanged in the other's (which may log more columns, such as the bias diagnostic's, and hold
more rows, such as those a resume adds)."""

from __future__ import annotations

import csv
from pathlib import Path

CLOCKS = {"eval.csv": ("wall_time",), "progress.csv": ("wall_time", "sps")}  # the columns that may differ


def _rows(path: Path, clocks: tuple[str, ...]) -> dict[str, dict[str, str]]:
    with open(path, newline="") as f:
        return {r["step"]: {k: v for k, v in r.items() if k not in clocks} for r in csv.DictReader(f)}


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
