"""Does each run of a longer study start as the shorter study's run of the same seed did?

    python experiments/same_start.py docs/study/walker2d-1m/runs docs/study/runs [--steps 100000]

For each run of LONG (task/label/seed) that SHORT also holds, every row of SHORT's eval.csv and progress.csv up
to ``--steps`` (the shorter budget) should be in LONG's run, equal but for the clocks (``first_difference``), where
both trained on the same CPU kind (XLA compiles for the CPU it finds, and the digits follow it) and neither
stopped and resumed inside those steps (a resume from before exact resume existed starts a fresh episode). Each
run gets one line: the same, where and how it parts, or why it is not compared. It decides nothing: the 1M
study's plan (docs/study/walker2d-1m/plan.md) reports it beside the verdict.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from dpsac.config import ConfigError
from dpsac.report.history import stops
from dpsac.report.load import load_runs, read_config
from dpsac.report.same import first_difference
from dpsac.runs import atomic_write_bytes
from dpsac.runs.reading import json_field, read_text


def cpu_kind(run: Path) -> tuple[str, ...]:
    config = read_config(run / "config.json") or {}
    return tuple(json_field(config, "hardware.cpu_isa", list, run / "config.json") or ())


def resumed_before(records: Path, run: Path, steps: int) -> list[int]:
    """The steps up to ``steps`` at which the run stopped and resumed (its sweep's events)."""
    config = read_config(run / "config.json") or {}
    every = json_field(config, "config.checkpoint_every", int, run / "config.json") or steps
    return [s for s in stops(records, run.relative_to(records).as_posix(), every) if s <= steps]


def up_to(run: Path, steps: int, into: Path) -> Path:
    """A copy of the run's eval.csv and progress.csv with only their rows up to ``steps``."""
    for name in ("eval.csv", "progress.csv"):
        if (run / name).exists():
            head, *rows = read_text(run / name).splitlines()
            kept = [r for r in rows if r and int(r.split(",", 1)[0]) <= steps]
            atomic_write_bytes(into / name, ("\n".join([head, *kept]) + "\n").encode())
    return into


def verdict(long: Path, short: Path, run_long: Path, run_short: Path, steps: int) -> str:
    if cpu_kind(run_long) != cpu_kind(run_short):
        kinds = f"{' '.join(cpu_kind(run_long)) or '?'} against {' '.join(cpu_kind(run_short)) or '?'}"
        return f"not compared: trained on another CPU kind ({kinds})"
    resumed = resumed_before(long, run_long, steps) + resumed_before(short, run_short, steps)
    if resumed:
        return f"not compared: resumed inside the first {steps:,} steps (at {', '.join(map(str, sorted(resumed)))})"
    with tempfile.TemporaryDirectory() as tmp:
        differ = first_difference(up_to(run_short, steps, Path(tmp)), run_long)
    return "the same in every row but the clocks" if differ is None else f"parts: {differ}"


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
                line = verdict(args.long, args.short, r.path, short[r.env, r.label, r.seed], args.steps)
                print(f"{r.env}/{r.label}/seed_{r.seed}: {line}")
    except ConfigError as e:
        raise SystemExit(f"same_start: {e}") from e


if __name__ == "__main__":
    main()
