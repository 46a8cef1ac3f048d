"""Does each run of a longer study start as the shorter study's run of the same seed did?

    python experiments/same_start.py docs/study/walker2d-1m/runs docs/study/runs [--steps 100000]

For each run of LONG (task/label/seed) that SHORT also holds, every row of SHORT's eval.csv and progress.csv up
to ``--steps`` (the shorter budget) should be in LONG's run, equal but for the clocks (``dpsac reproduce``'s
comparison), where both trained on the same CPU kind (XLA compiles for the CPU it finds, and the digits follow
it) and neither stopped and resumed inside those steps (a resume from before exact resume existed starts a fresh
episode). Each run gets one line: the same, where and how it parts, or why it is not compared. It decides
nothing: the 1M study's plan (docs/study/walker2d-1m/plan.md) reports it beside the verdict.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dpsac.config import ConfigError
from dpsac.report.load import load_runs
from dpsac.reproduce import Record, compare, read_record
from dpsac.runs.reading import json_strings


def cpu_kind(record: Record) -> tuple[str, ...]:
    return tuple(json_strings(record.meta, "hardware.cpu_isa", record.path / "config.json") or ())


def verdict(run_long: Path, run_short: Path, steps: int) -> str:
    """``dpsac reproduce``'s comparison of the shorter run's rows up to ``steps`` with the longer run's."""
    long, short = read_record(run_long), read_record(run_short)
    if cpu_kind(long) != cpu_kind(short):
        kinds = f"{' '.join(cpu_kind(long)) or '?'} against {' '.join(cpu_kind(short)) or '?'}"
        return f"not compared: trained on another CPU kind ({kinds})"
    resumed = sorted(s for s in (*long.stops, *short.stops) if s <= steps)
    if resumed:
        return f"not compared: resumed inside the first {steps:,} steps (at {', '.join(map(str, resumed))})"
    said = compare(short, run_long, steps)
    return "the same in every row but the clocks" if said.identical else f"parts: {'; '.join(said.lines)}"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("long", type=Path, help="the longer study's records")
    parser.add_argument("short", type=Path, help="the shorter study's records")
    parser.add_argument("--steps", type=int, default=100_000, help="the shorter budget (default: 100000)")
    args = parser.parse_args()
    try:
        short = {(r.env, r.label, r.seed): r.path for r in load_runs(args.short)}
        for r in sorted(load_runs(args.long), key=lambda r: (r.env, r.label, r.seed)):
            if (r.env, r.label, r.seed) in short:
                line = verdict(r.path, short[r.env, r.label, r.seed], args.steps)
                print(f"{r.env}/{r.label}/seed_{r.seed}: {line}")
    except ConfigError as e:
        raise SystemExit(f"same_start: {e}") from e


if __name__ == "__main__":
    main()
