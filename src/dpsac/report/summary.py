"""summary.json's entries: each run and each group with every number of the tables and curves, made JSON-safe."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from dpsac.report.load import RunData
from dpsac.report.stats import Group, display


def json_safe(x: Any) -> Any:
    """NaN and infinities are not JSON: they become null."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [json_safe(v) for v in x]
    return x


def group_summary(
    g: Group, budgets: Sequence[int], band: tuple[Any, Any] | None, bias: dict[str, Any] | None = None
) -> dict[str, Any]:
    out: dict[str, Any] = {
        "env": g.env,
        "label": g.label,
        "display": display(g.label),
        "algo": g.runs[0].algo,
        "seeds": list(g.seeds),
        "n": g.n,
        "complete": g.complete,
        "notes": list(g.notes),
    }
    if not g.has_curve:
        return out
    out.update(
        {
            "peak_of_mean": g.peak_of_mean().to_dict(),
            "mean_of_peaks": g.mean_of_peaks().to_dict(),
            "final": g.final().to_dict(),
            "budgets": {str(b): (s.to_dict() if (s := g.at_budget(b)) else None) for b in budgets},
            "curve": {
                "steps": g.steps.tolist(),
                "mean": g.values.mean(axis=0).tolist(),
                "min": g.values.min(axis=0).tolist(),
                "max": g.values.max(axis=0).tolist(),
                "per_seed": {str(s): g.values[i].tolist() for i, s in enumerate(g.seeds)},
                **({"ci95_low": band[0].tolist(), "ci95_high": band[1].tolist()} if band else {}),
            },
            **({"bias": bias} if bias is not None else {}),
        }
    )
    return out


def run_summary(r: RunData) -> dict[str, Any]:
    return {
        "env": r.env,
        "label": r.label,
        "algo": r.algo,
        "seed": r.seed,
        "state": r.state,
        "step": r.step,
        "total_steps": r.total_steps,
        "evaluations": len(r.steps),
        "path": str(r.path),
    }
