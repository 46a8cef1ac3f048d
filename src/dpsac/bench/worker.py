"""The worker side of ``dpsac bench``: one measurement in the fresh process ``process.run_worker`` started, its
result printed as one JSON line."""

from __future__ import annotations

import json

from dpsac.bench.end_to_end import worker_ours, worker_theirs
from dpsac.bench.population import worker_sweep
from dpsac.bench.process import start_worker
from dpsac.bench.update import worker_update


def work(argv: list[str]) -> int:
    """One measurement, in the fresh process ``process.run_worker`` started: its result as one JSON line."""
    start_worker()
    kind, *rest = argv
    if kind == "ours":
        result = worker_ours(
            *(rest[0], rest[1], int(rest[2]), int(rest[3]), int(rest[4]), int(rest[5])),
            *(rest[6], rest[7], rest[8], rest[9] == "1"),
        )
    elif kind == "theirs":
        result = worker_theirs(rest[0], rest[1], rest[2], int(rest[3]), int(rest[4]), int(rest[5]), int(rest[6]))
    elif kind == "sweep":
        result = worker_sweep(rest[0], rest[1], int(rest[2]), int(rest[3]), int(rest[4]), int(rest[5]))
    else:
        result = worker_update(rest[0], rest[1], int(rest[2]), rest[3])
    print(json.dumps(result))
    return 0
