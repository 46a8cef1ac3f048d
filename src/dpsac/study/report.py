"""A study's results page from its committed records alone, by its plan's analysis: each task's verdict on the
primary score first, then the table, and summary.json with the verdicts; never before every planned run is
done, unless asked for an interim look, which every page it writes then says."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dpsac import runs
from dpsac.config import ConfigError
from dpsac.study.plan import StudyPlan


def _records_done(plan: StudyPlan, records: Path) -> tuple[int, list[str]]:
    """How many planned runs have finished records, and the names of those that have none yet."""
    from dpsac.report.load import read_status

    missing = []
    for cfg in plan.configs():
        name = runs.run_dir_for(".", cfg).as_posix()
        status = read_status(records / name / "status.json")
        if not status or status["state"] not in ("done", "diverged"):
            missing.append(name)
    return plan.runs - len(missing), missing


def _options(plan: StudyPlan, figures: bool) -> Any:
    from dpsac.report import ReportOptions
    from dpsac.report.compare import LEVEL, PERMUTATIONS

    if plan.primary.kind not in ("window", "at-budget"):
        raise ConfigError(
            f"scores.primary.kind={plan.primary.kind!r}: dpsac study report judges a window or the value at the "
            "budget so far; report this one with dpsac report"
        )
    if plan.level != LEVEL or plan.permutations != PERMUTATIONS:
        raise ConfigError(
            f"statistics.level={plan.level} and permutations={plan.permutations}: dpsac study report computes "
            f"{LEVEL} and {PERMUTATIONS:,} so far"
        )
    return ReportOptions(
        bootstrap_band=True,
        reps=plan.bootstrap_reps,
        budgets=(plan.budget,),
        seed=plan.bootstrap_seed,
        compare=((plan.variant, plan.baseline),),
        compare_window=(plan.primary.steps or 0) if plan.primary.kind == "window" else 0,
        figures=figures,
    )


def study_report(plan: StudyPlan, records: Path, out: Path, interim: bool, figures: bool = True) -> dict[str, Any]:
    """The results page (README.md), the report's files and summary.json with the verdicts, into ``out``."""
    from dpsac.report import make_report
    from dpsac.report.compare import leader, signed_interval

    done, missing = _records_done(plan, records)
    if missing and not interim:
        raise ConfigError(
            f"{done} of {plan.runs} planned runs are done ({missing[0]} is not): a study is judged once every run "
            "is; --interim writes an interim look, marked so on every page"
        )
    summary = make_report(records, out, _options(plan, figures))
    pair = (plan.variant, plan.baseline)
    verdicts = {
        c["env"]: {"verdict": leader(c), "diff": c["mean_difference"], "comparison": c}
        for c in summary["comparisons"]
        if (c["a"], c["b"]) == pair and c["budget"] == plan.budget and c["env"] in plan.tasks
    }
    banner = [f"**Interim: {done} of {plan.runs} planned runs are done; nothing here is the study's answer.**", ""]
    answer = "; ".join(f"{env}: {v['verdict']} ({signed_interval(v['diff'])})" for env, v in sorted(verdicts.items()))
    lines = [
        f"# {plan.question}",
        "",
        *(banner if missing else []),
        f"By the plan's rule ([plan.md](plan.md)), on {plan.primary.describe(plan.budget)}, {plan.variant} − "
        f"{plan.baseline} with its 95% stratified bootstrap interval: {answer or 'no task has both labels yet'}.",
        "",
        "| task | verdict | difference [95% CI] | seeds (variant, baseline) |",
        "|---|---|---|---|",
        *(
            f"| {env} | {v['verdict']} | {signed_interval(v['diff'])} | {v['comparison']['a_stat']['n']}, "
            f"{v['comparison']['b_stat']['n']} |"
            for env, v in sorted(verdicts.items())
        ),
        "",
        "The comparison in full: [compare.md](compare.md); the curves: `curves.png`; every number: `summary.json`.",
        "",
        "From the records alone, again:",
        "",
        "```bash",
        f"dpsac study report {plan.path}" + (" --interim" if missing else ""),
        "```",
        "",
    ]
    study = {"complete": not missing, "interim": bool(missing), "runs_done": done, "runs": plan.runs}
    summary["study"] = {
        **study,
        "tasks": {env: {"verdict": v["verdict"], "comparison": v["comparison"]} for env, v in verdicts.items()},
    }
    runs.atomic_write_bytes(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    runs.atomic_write_bytes(out / "README.md", "\n".join(lines).encode())
    if missing:  # the report's own pages say it too, so that none of them is read as the answer
        for name in summary["files"]:
            if name.endswith(".md"):
                page = out / name
                runs.atomic_write_bytes(page, ("\n".join(banner) + "\n" + page.read_text()).encode())
    return summary
