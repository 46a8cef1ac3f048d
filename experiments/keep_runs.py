"""Copy what the report reads of every finished run under SRC into DEST, to be committed beside a study.

    python experiments/keep_runs.py ~/parity/runs docs/parity/runs

A run directory is mostly its checkpoint (the replay buffer: megabytes); once the run is done, the report needs
only its config.json, status.json and eval.csv (``dpsac.report.load.RECORD_FILES``), a few kilobytes, and the
sweep's events.jsonl for the provenance (commands, wall time); progress.csv is kept too (tens of kilobytes: the
temperature, losses and entropy through training, for a look at how two runs differ). The copying is
``dpsac.study.records.keep_runs``, which `dpsac study run` uses for a study's records. Kept in the repository,
they let a later session, on another machine, add seeds to a study and remake its report from every run so
far: ``dpsac report DEST ...``. Runs not finished are left out (they cannot be resumed from their records); a
run already in DEST is overwritten only by a finished one; the events are merged line by line, each line once.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from dpsac.config import ConfigError
from dpsac.study.records import keep_runs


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
