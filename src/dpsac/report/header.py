"""What every page of a report opens with: what its numbers were made from, by which code, where, and how."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from dpsac.report.load import RunData
from dpsac.report.stats import Group, display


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


def page_header(
    runs_dir: str | Path, all_runs: Sequence[RunData], groups: Sequence[Group], provenance: Any
) -> list[str]:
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
