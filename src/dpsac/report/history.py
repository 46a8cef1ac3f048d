"""A run's training history as its sweep's events tell it: where it stopped and resumed, and its fresh starts.

A resume starts the episode in progress afresh (docs/reliability.md), so a run's stops are part of what it
trained; a fresh start (a first start, or one without a checkpoint to resume from) begins its history again.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dpsac.report.load import read_events


def run_events(records: Path, name: str) -> list[dict[str, Any]] | None:
    """The events of run ``name`` (``<env>/<label>/seed_<k>``) in ``records``' sweep log, oldest first; None
    where the records hold no sweep log (a run trained without a sweep). A damaged log is a ConfigError."""
    events = read_events(records)
    if events is None:
        return None
    return sorted((e for e in events if e.get("run") == name), key=lambda e: str(e["time"]))


def stops(records: Path, name: str, checkpoint_every: int) -> list[int]:
    """The steps run ``name``'s training stopped at and resumed from since its last fresh start, in order.

    A SIGTERM checkpoints where the run stands (an ``interrupted`` event names the step); a run killed outright
    resumes from its last periodic checkpoint, at or below the step its status had reached.
    """
    points: list[int] = []
    interrupted: int | None = None
    for e in run_events(records, name) or []:
        if e["event"] == "interrupted":
            interrupted = e.get("step")  # None: stopped before its status recorded a step
        elif e["event"] == "start":
            if e.get("mode") == "resume":
                reached = int(e["reached"])
                points.append(reached if reached == interrupted else reached - reached % checkpoint_every)
            else:
                points = []
            interrupted = None
    return points


def fresh_starts(records: Path, name: str) -> int:
    """How many times run ``name`` started from step 0: 1 for a run never started again without its checkpoint."""
    return sum(e["event"] == "start" and e.get("mode") != "resume" for e in run_events(records, name) or [])
