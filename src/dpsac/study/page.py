"""The plan page (plan.md): the plan file in words, for the user to commit before the first run."""

from __future__ import annotations

from dpsac.study.plan import StudyPlan


def _options(options: dict[str, object]) -> str:
    return ", ".join(f"`{k}={v}`" for k, v in options.items()) or "dpsac's defaults"


def _steps(steps: tuple[int, ...]) -> str:
    return ", ".join(f"{s:,}" for s in steps)


def _code(plan: StudyPlan, commit: str, lock: str) -> str:
    where = f"installed from its lock (`{lock}`) into the clone's own environment"
    if plan.commit:
        return f"commit `{commit}`, {where}"
    return (
        f"the commit that commits this page with `{plan.path.name}` (`git log -1 -- {plan.path.name} plan.md`; the "
        f"work tree was at `{commit}` when the page was written), {where}"
    )


def plan_page(plan: StudyPlan, commit: str, lock: str) -> str:
    """plan.md for ``plan``: what runs, from which code, how each seed is scored and how the verdict is given."""
    b, v = plan.baseline, plan.variant
    sets = " ".join(
        f"--set {k}={','.join(map(str, x)) if isinstance(x, tuple) else x}" for k, x in plan.settings.items()
    )
    lines = [
        f"# The plan: {plan.question.rstrip('?')}?",
        "",
        "This page was written by `dpsac study plan` from the plan file "
        f"`{plan.path.name}` and committed with it before the first run of the study started; `dpsac study run` "
        "refuses to start while either differs from its commit. Nothing below changes once a run has started; a "
        "later change of plan is a new study with a plan of its own.",
        "",
        "## The question",
        "",
        plan.question,
        "",
        "## What runs",
        "",
        "| | |",
        "|---|---|",
        f"| tasks | {', '.join(plan.tasks)} |",
        *(f"| label `{name}` | {_options(opts)} |" for name, opts in plan.labels.items()),
        f"| seeds | {', '.join(map(str, plan.seeds))} for every label on every task: {plan.runs} runs |",
        f"| budget | {plan.budget:,} environment steps |",
        f"| every run | {_options(plan.settings)}; otherwise dpsac's defaults (Table 1) |",
        f"| code | {_code(plan, commit, lock)} |",
        f"| where | `{plan.root}`: the clone, its environment, the runs and the cache, outside the work tree; "
        f"{plan.workers} runs at a time, one core and one XLA thread each |",
        f"| records | `{plan.records}`: each finished run's records, committed as it finishes |",
        "",
        "The runs go seed by seed (every task and label of one seed, then the next), so that at any time the "
        "finished runs hold every label at the same seeds." + (f" Every run is trained with `{sets}`." if sets else ""),
        "",
        "## The scores",
        "",
        f"- **Primary**: {plan.primary.describe(plan.budget)}.",
        *(f"- **Secondary**: {s.describe(plan.budget)}." for s in plan.secondary),
        *(
            [f"- **The curve's story, deciding nothing**: each label's evaluation at {_steps(plan.story)} steps."]
            if plan.story
            else []
        ),
        "",
        "## The statistics",
        "",
        f"Per task, on the primary score (and the same on each secondary score, reported beside it): each label's "
        f"mean ± S.D. across seeds (sample S.D.) and its IQM; the difference of the means, {v} − {b}, with its "
        f"{plan.level:.0%} stratified percentile bootstrap interval (each label's seeds resampled apart, "
        f"{plan.bootstrap_reps:,} resamples, bootstrap seed {plan.bootstrap_seed}); the IQM ratio IQM({v}) / "
        f"IQM({b}) with its interval from the same resamples; the two-sided permutation p-value of the IQM "
        f"difference ({plan.permutations:,} relabellings)."
        + (
            " Across the tasks: the probability of improvement P("
            + v
            + " > "
            + b
            + ") with its interval, and the aggregate IQM of normalised scores"
            + (" (D4RL's random and expert returns)" if plan.normalise == "d4rl" else "")
            + "."
            if len(plan.tasks) > 1
            else ""
        ),
        "",
        "## The verdict",
        "",
        f"Per task, from the primary score's difference interval: above 0, **{v} ahead**; below 0, **{b} ahead**; "
        "containing 0, **no difference shown**. The secondary scores and the p-values are reported and decide "
        "nothing."
        + (
            " Across the tasks, the same rule on the probability of improvement's interval against 0.5."
            if len(plan.tasks) > 1
            else ""
        ),
        "",
        "## Rules while it runs",
        "",
        "- No seed is added, dropped or rerun after its result is seen. A run that stops resumes from its last "
        "checkpoint, going on with its interrupted episode where its task's state can be saved.",
        "- A run whose checkpoint is lost (a new machine) starts again from step 0, and the results page lists it.",
        "- A run the trainer stops as diverged is a result, not a crash: it is not trained again, and it is scored "
        "by the evaluations it reached.",
        "",
    ]
    return "\n".join(lines)
