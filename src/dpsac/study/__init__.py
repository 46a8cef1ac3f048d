"""Pre-registered comparisons: a plan file fixes a study's runs and analysis before any result is seen.

``dpsac study check PLAN`` validates the plan and prints what it will run and what that costs (core-hours from
the rates of runs already recorded, wall time for the plan's workers); ``dpsac study plan PLAN`` writes the plan
page to commit before the first run; ``dpsac study run PLAN`` trains the runs (dpsac.study.run); ``dpsac study
status PLAN`` says where each run stands and what is left; ``dpsac study report PLAN`` gives the verdicts.
"""

from __future__ import annotations

import subprocess
from collections.abc import Sequence
from pathlib import Path

from dpsac import runs
from dpsac.config import Config, ConfigError
from dpsac.study.cost import Rate, makespan, measured_rates, rate_for, updating_steps
from dpsac.study.page import plan_page
from dpsac.study.plan import Score, StudyPlan, load_plan

__all__ = ["Score", "StudyPlan", "check", "load_plan", "plan_page", "repository", "status", "write_plan_page"]


def repository(plan: StudyPlan) -> Path:
    """The git work tree the plan file is in: its records and its page are committed there."""
    try:
        top = subprocess.run(
            ["git", "-C", str(plan.path.resolve().parent), "rev-parse", "--show-toplevel"],
            capture_output=True,
            text=True,
            timeout=10,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        raise ConfigError(
            f"plan {str(plan.path)!r} is not inside a git repository: a study's records are committed"
        ) from None
    return Path(top)


def _head(repo: Path) -> str:
    """The commit the work tree is at: the code a plan without its own commit pins."""
    head = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True)
    if head.returncode != 0:
        raise ConfigError(f"{str(repo)!r} has no commit yet: commit the code a study is to run first")
    return head.stdout.strip()


def _hours(cfg: Config, rate: Rate | None, start: int = 0) -> float | None:
    return None if rate is None else rate.seconds * updating_steps(cfg, start) / 3600


def _estimate(
    configs: Sequence[Config],
    starts: Sequence[int],
    roots: Sequence[Path],
    workers: int,
    own: Sequence[Rate | None] = (),
) -> list[str]:
    """The cost of ``configs`` from ``starts`` on: each at its own measured rate (``own``, a run under way) where
    it has one, else at the rate of the recorded runs of its task and algorithm."""
    rates = measured_rates(roots)
    mine = [*own, *[None] * (len(configs) - len(own))]
    per_run = [(cfg, r or rate_for(cfg, rates)) for cfg, r in zip(configs, mine, strict=True)]
    hours = [_hours(cfg, r, s) for (cfg, r), s in zip(per_run, starts, strict=True)]
    if any(h is None for h in hours):
        missing = sorted({cfg.algo for (cfg, r) in per_run if r is None})
        return [
            f"cost: no measured rate for {', '.join(missing)} under {', '.join(map(str, roots))}; "
            "measure one core with `dpsac bench --only e2e --threads 1`"
        ]
    known = [h for h in hours if h is not None]
    sources = sorted({r.source for _, r in per_run if r is not None})
    total = f"{sum(known):.{0 if sum(known) >= 10 else 1}f}"
    return [
        f"cost: {total} core-hours; {makespan(known, workers):.1f} h of wall time with {workers} runs at a "
        f"time (one core each), at the training rates of {'; '.join(sources)} (recorded under "
        f"{', '.join(map(str, roots))})",
        "      (training only: evaluations add a few per cent, and a core shared with other work trains slower)",
    ]


def _n(n: int, word: str) -> str:
    return f"{n} {word}" + ("" if n == 1 else "s")


def check(plan: StudyPlan, rates_from: Sequence[Path]) -> str:
    """What the plan runs and costs, in a few lines."""
    repo = repository(plan)
    commit = plan.commit or f"the commit that commits the plan and its page (the work tree is at {_head(repo)})"
    lines = [
        f"plan {plan.path}: valid",
        f"question: {plan.question}",
        f"runs: {plan.runs} = {_n(len(plan.tasks), 'task')} x {_n(len(plan.labels), 'label')} "
        f"({', '.join(plan.labels)}) x {_n(len(plan.seeds), 'seed')}, {plan.budget:,} steps each; {plan.variant} "
        f"against {plan.baseline}",
        f"code: {commit}",
        f"records: {repo / plan.records}; runs under {plan.root}",
    ]
    return "\n".join(lines + _estimate(plan.configs(), [0] * plan.runs, rates_from, plan.workers))


def write_plan_page(plan: StudyPlan, out: Path) -> Path:
    """plan.md beside the plan file (or at ``out``), from the plan and its commit."""
    if out.exists():
        raise ConfigError(
            f"{str(out)!r} exists: a plan page is written once, before the first run, and then stays as committed; "
            "give --out to write another"
        )
    repo = repository(plan)
    commit = plan.commit or _head(repo)
    runs.atomic_write_bytes(out, plan_page(plan, commit, "locks/dev.txt").encode())
    return out


def _own_rate(run_dir: Path, name: str) -> Rate | None:
    """A run under way's own training rate, from its status.json, where it has trained long enough to tell."""
    from dpsac.sweep.records import read_status

    st = read_status(run_dir)
    seconds, steps = st.get("train_time_s"), st.get("steps_with_updates")
    if isinstance(seconds, int | float) and isinstance(steps, int) and steps >= 1000 and seconds > 0:
        return Rate(seconds / steps, 1, f"{name} so far")
    return None


def status(plan: StudyPlan, rates_from: Sequence[Path]) -> str:
    """Each run's state and step, from the committed records and the study root's runs, and what is left."""
    from dpsac.study.records import committed
    from dpsac.sweep.records import run_status

    repo = repository(plan)
    root = Path(plan.root).expanduser() / "runs"
    rows, left, starts, own = [], [], [], []
    for cfg in plan.configs():
        name = runs.run_dir_for(".", cfg).as_posix()
        if committed(repo / plan.records, name):  # done, or diverged: the plan's rule scores what it reached
            rows.append(f"{name:<40} done (committed)")
            continue
        st = run_status(root, name, plan.budget)
        rows.append(f"{name:<40} {st.state:<11} {st.step:>9,}/{plan.budget:,}" + (f"  {st.error}" if st.error else ""))
        left.append(cfg)
        starts.append(st.step)
        own.append(_own_rate(root / name, name))
    done = plan.runs - len(left)
    lines = [*rows, f"{done} of {plan.runs} runs done and committed; {len(left)} to go"]
    if left:
        lines += _estimate(left, starts, rates_from, plan.workers, own)
    return "\n".join(lines)
