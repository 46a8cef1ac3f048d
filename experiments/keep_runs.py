"""Copy what the report reads of every finished run under SRC into DEST, to be committed beside a study.

    python experiments/keep_runs.py ~/parity/runs docs/parity/runs

A run directory is mostly its checkpoint (the replay buffer: megabytes); once the run is done, the report needs
only its config.json, status.json and eval.csv (``dpsac.report.load.RECORD_FILES``), a few kilobytes, and the
sweep's events.jsonl for the provenance (commands, wall time); progress.csv is kept too (tens of kilobytes: the
temperature, losses and entropy through training, for a look at how two runs differ). Kept in the repository,
they let a later session, on another machine, add seeds to a study and remake its report from every run so
far: ``dpsac report DEST ...``. Runs not finished are left out (they cannot be resumed from their records); a
run already in DEST is overwritten only by a finished one; the events are merged line by line, each line once.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dpsac.config import ConfigError
from dpsac.report.load import RECORD_FILES, load_runs
from dpsac.runs import atomic_write_bytes
from dpsac.sweep import SWEEP_DIR

KEPT_FILES = (*RECORD_FILES, "progress.csv")


def keep_runs(src: Path, dest: Path) -> list[str]:
    """Copies the records of ``src``'s finished runs into ``dest``; returns the names of the runs copied."""
    kept = []
    for run in load_runs(src):
        if not run.finished:
            continue
        target = dest / run.path.relative_to(src)
        target.mkdir(parents=True, exist_ok=True)
        for name in KEPT_FILES:
            if (run.path / name).exists():
                atomic_write_bytes(target / name, (run.path / name).read_bytes())  # committed: never half a file
        kept.append(run.name)
    events = src / SWEEP_DIR / "events.jsonl"
    if events.exists():
        out = dest / SWEEP_DIR / "events.jsonl"
        out.parent.mkdir(parents=True, exist_ok=True)
        old = out.read_text().splitlines() if out.exists() else []
        seen = set(old)
        new = [line for line in events.read_text().splitlines() if line.strip() and line not in seen]
        atomic_write_bytes(out, "".join(f"{line}\n" for line in old + new).encode())
    return kept


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("src", type=Path, help="a sweep's --out: <src>/<env>/<label>/seed_<k>/")
    p.add_argument("dest", type=Path, help="where the records go, in the same layout")
    ns = p.parse_args()
    try:
        kept = keep_runs(ns.src, ns.dest)
    except ConfigError as e:
        raise SystemExit(f"keep_runs: {e}") from None
    print(f"keep_runs: {len(kept)} finished runs of {ns.src} kept in {ns.dest}")


if __name__ == "__main__":
    main()
