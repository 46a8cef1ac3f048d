"""The study's results page from its records, by the analysis its plan fixes (docs/study/plan.md).

    python experiments/study_report.py [docs/study/runs] [--out docs/study] [--readme README.md]
        [--videos docs/img/agents] [--earlier docs/parity/tanh-eps/runs] [--diverged docs/study/diverged]

Two reports of the runs: the primary score (each seed's mean over its evaluations in (75k, 100k]: `dpsac report RUNS
--out OUT --budgets 100000 --compare dpsac:sac --compare-window 25000 --bootstrap-band`) into OUT, and the secondary
(the evaluation at 100k) into OUT/at-budget. Then OUT/README.md: the answer per task by the plan's verdict rule, the
Table 2-shaped table beside the paper's figures at 1M steps (and TD3's 100k figures where the parity runs have
them), the figures, the permutation p-values, the runs that were stopped and resumed or started again, the plan's
reproducibility check against the earlier records of some of its seeds (EARLIER), and the commands; and the
verdicts, in the plan's words, into OUT/summary.json under "study". Whatever follows the marker line in an existing
README.md (the hand-written part of the page) is kept as it is. Each task's video of its DP-SAC agent
(VIDEOS/<task>.webm, written by experiments/make_trained.py) is embedded where it exists. With --readme, the block
between README_START and README_END in that file becomes the short table of the verdicts, for the project's landing
page. The runs the trainer stopped as diverged, whose records experiments/study.sh keeps apart (DIVERGED), are scored by
the plan's rule for them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from dpsac.config import Config, ConfigError
from dpsac.report import ReportOptions, make_report
from dpsac.report.compare import compare_values, leader, signed_interval
from dpsac.report.history import fresh_starts, stops
from dpsac.report.load import RunData, load_runs
from dpsac.report.same import first_difference
from dpsac.report.stats import display, window_mask
from dpsac.runs import atomic_write_bytes

TASKS = ("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
SEEDS = 10  # per label and task (the plan)
BUDGET, WINDOW = 100_000, 25_000
REPS = 2_000  # bootstrap resamples, as the plan fixes
# the paper's Table 2 (max evaluation reward at 1M steps on the -v2 tasks): SAC, DP-SAC
PAPER = {
    "Ant-v5": ((4536.18, 1425.31), (5151.27, 1600.29)),
    "HalfCheetah-v5": ((8308.59, 4298.95), (9158.21, 4414.13)),
    "Hopper-v5": ((2905.15, 1388.34), (2812.76, 1311.20)),
    "Walker2d-v5": ((3611.99, 1670.66), (4357.33, 2090.74)),
}
TD3_CONTEXT = Path("docs/parity/td3/summary.json")  # TD3's parity runs at 100k, where they exist
MARKER = "<!-- Everything below this line is written by hand; experiments/study_report.py keeps it. -->"
README_START = "<!-- the study's verdicts: experiments/study_report.py --readme writes from here -->"
README_END = "<!-- to here -->"
VIDEOS = Path("docs/img/agents")
# the plan's reproducibility check: earlier SAC records at the plan's settings (without the bias diagnostic), of
# Hopper-v5 seeds 4-9 and Walker2d-v5 seeds 0-4, against the study's runs of the same seeds; it decides nothing
EARLIER, EARLIER_LABEL = Path("docs/parity/tanh-eps/runs"), "sac-tanh-eps"
# the records of the runs the trainer stopped as diverged, which experiments/study.sh keeps apart from RUNS and
# never trains again: the plan scores each over the evaluations of the window it reached
DIVERGED = Path("docs/study/diverged")


def report(runs: Path, out: Path, window: int, reps: int) -> dict[str, Any]:
    options = ReportOptions(
        bootstrap_band=True, reps=reps, budgets=(BUDGET,), compare=(("dpsac", "sac"),), compare_window=window, seed=0
    )
    return make_report(runs, out, options)


def by_task(summary: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {c["env"]: c for c in summary["comparisons"] if c["budget"] == BUDGET}


def td3_context() -> dict[str, dict[str, Any]]:
    if not TD3_CONTEXT.exists():
        return {}
    groups = json.loads(TD3_CONTEXT.read_text())["groups"]
    return {
        g["env"]: g["budgets"][str(BUDGET)] for g in groups if g["label"] == "td3" and g["budgets"].get(str(BUDGET))
    }


def fmt(stat: dict[str, Any]) -> str:
    sd = stat["sd"]
    return (
        f"{stat['mean']:.0f} ± {sd:.0f} ({stat['n']})"
        if sd is not None and math.isfinite(sd)
        else f"{stat['mean']:.0f} ({stat['n']})"
    )


def runs_done(summary: dict[str, Any]) -> int:
    return sum(1 for r in summary["runs"] if r["state"] == "done" and r["step"] >= r["total_steps"])


def listed(items: list[str]) -> str:
    """Names joined as prose: "A", "A and B", "A, B and C"."""
    return items[0] if len(items) == 1 else ", ".join(items[:-1]) + " and " + items[-1]


def plain(
    primary: dict[str, dict[str, Any]], lowest: dict[str, dict[str, Any]] | None = None, figures: bool = True
) -> str:
    """The verdicts in a sentence, tasks grouped by verdict: "DP-SAC returns more than SAC on A (+40 [+10, +70]);
    no difference is shown on B and C (...)", a task with a diverged run that reached no score given twice."""
    words = {
        "DP-SAC ahead": "DP-SAC returns more than SAC on {}",
        "SAC ahead": "SAC returns more than DP-SAC on {}",
        "no difference shown": "no difference is shown on {}",
    }
    grouped: dict[str, list[str]] = {}
    for env in TASKS:
        c, low = primary.get(env), (lowest or {}).get(env)
        if c is None:
            grouped.setdefault("not run yet", []).append(env)
            continue
        said = [signed_interval(c["mean_difference"])] if figures else []
        if low:
            twice = f"{leader(low)}, {signed_interval(low['mean_difference'])}" if figures else leader(low)
            said.append(f"with its diverged run scored as the task's lowest: {twice}")
        grouped.setdefault(leader(c), []).append(f"{env} ({'; '.join(said)})" if said else env)
    parts = [words[v].format(listed(grouped[v])) for v in words if v in grouped]
    if "not run yet" in grouped:
        parts.append(f"{listed(grouped['not run yet'])} not run yet")
    text = "; ".join(parts)
    return text[0].upper() + text[1:]


def answer(
    primary: dict[str, dict[str, Any]],
    aggregate: dict[str, Any] | None,
    complete: bool,
    lowest: dict[str, dict[str, Any]] | None = None,
) -> str:
    """The first paragraph: the verdict on each task (twice where a diverged run reached no score: ``lowest``
    holds the comparison with it scored as the task's lowest), and across them."""
    lead = (
        "After 100,000 steps, with 10 seeds of each on every task: "
        if complete
        else "**The study is still running: these are the runs finished so far, and no verdict is final.** So far: "
    )
    text = (
        lead
        + plain(primary, lowest)
        + ". Each figure is DP-SAC's mean return minus SAC's with its 95% interval; by the plan's rule, a task goes "
        "to the one ahead only where that interval leaves out 0."
    )
    poi = next(
        (p for p in (aggregate or {}).get("probability_of_improvement", []) if p["x"] == "dpsac" and p["y"] == "sac"),
        None,
    )
    if poi:
        low, high = poi["ci95"]
        across = "DP-SAC ahead" if low > 0.5 else "SAC ahead" if high < 0.5 else "no difference shown"
        text += (
            f" Across the tasks, the probability that a DP-SAC run beats a SAC run is {poi['p']:.2f} "
            f"[{low:.2f}, {high:.2f}] ({across})."
        )
    return text


def table(
    primary: dict[str, dict[str, Any]],
    secondary: dict[str, dict[str, Any]],
    lowest: dict[str, dict[str, Any]] | None = None,
) -> list[str]:
    td3 = td3_context()
    lines = [
        "| task | SAC mean ± S.D. (n) | DP-SAC mean ± S.D. (n) | difference [95% CI] | IQM ratio [95% CI] | verdict | "
        "at 100k alone: difference | TD3 at 100k (n) | paper at 1M: SAC | paper at 1M: DP-SAC |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for env in TASKS:
        (ps, psd), (pd, pdd) = PAPER[env]
        paper = f"{ps:.0f} ± {psd:.0f} | {pd:.0f} ± {pdd:.0f}"
        t = fmt(td3[env]) if env in td3 else "-"
        c, s = primary.get(env), secondary.get(env)
        if c is None:
            lines.append(f"| {env} | not run yet | | | | | | {t} | {paper} |")
            continue
        lines.append(
            f"| {env} | {fmt(c['b_stat'])} | {fmt(c['a_stat'])} | {signed_interval(c['mean_difference'])} "
            f"| {ratio(c)} | {leader(c)} | {signed_interval(s['mean_difference']) if s else '-'} | {t} | {paper} |"
        )
        low = (lowest or {}).get(env)
        if low is not None:
            lines.append(
                f"| {env}, its diverged run scored as the task's lowest | {fmt(low['b_stat'])} | "
                f"{fmt(low['a_stat'])} | {signed_interval(low['mean_difference'])} | {ratio(low)} | {leader(low)} | "
                "| | | |"
            )
    return lines


def ratio(c: dict[str, Any]) -> str:
    r = c["iqm_ratio_ci"]
    return "-" if c["iqm_ratio"] is None else f"{c['iqm_ratio']:.2f} [{r['low']:.2f}, {r['high']:.2f}]"


def readme_block(
    primary: dict[str, dict[str, Any]], done: int, complete: bool, lowest: dict[str, dict[str, Any]] | None = None
) -> list[str]:
    """The landing page's verdicts in a sentence, then its table: each task's means, the difference with its
    interval, and the verdict."""
    lines = [
        (
            "After 100,000 steps, with 10 seeds of each"
            if complete
            else f"So far ({done} of {2 * SEEDS * len(TASKS)} runs done, no verdict final)"
        )
        + f": {plain(primary, lowest, figures=False)}. Each seed's score is its mean evaluation return over "
        "(75k, 100k]:",
        "",
        "| task | SAC, mean ± S.D. (n) | DP-SAC, mean ± S.D. (n) | DP-SAC − SAC [95% CI] | verdict |",
        "|---|---|---|---|---|",
    ]
    for env in TASKS:
        c = primary.get(env)
        lines.append(
            f"| {env} | {fmt(c['b_stat'])} | {fmt(c['a_stat'])} | {signed_interval(c['mean_difference'])} "
            f"| {leader(c)} |"
            if c
            else f"| {env} | not run yet | | | |"
        )
    lines += [
        "",
        "The table beside the paper's, the curves and the plan fixed in advance: [the study](docs/study/README.md).",
    ]
    return lines


def check_readme(path: Path) -> str:
    """The landing page's text, refused before anything is computed when it lacks the block's markers."""
    text = path.read_text() if path.is_file() else ""
    if README_START not in text or README_END not in text.split(README_START, 1)[1]:
        raise ConfigError(f"readme={str(path)!r} is invalid: it lacks the lines {README_START!r} and {README_END!r}")
    return text


def write_readme(path: Path, block: list[str]) -> None:
    head, rest = check_readme(path).split(README_START, 1)
    text = head + README_START + "\n" + "\n".join(block) + "\n" + README_END + rest.split(README_END, 1)[1]
    atomic_write_bytes(path, text.encode())  # the landing page and the study's: whole or not at all


def p_values(primary: dict[str, dict[str, Any]]) -> list[str]:
    """The permutation p-values of the IQM difference, which the plan reports and lets decide nothing."""
    found = [f"{env} {primary[env]['iqm_permutation_p']:.2f}" for env in TASKS if env in primary]
    if not found:
        return []
    return [
        "The two-sided permutation p-values of IQM(DP-SAC) − IQM(SAC), reported as the plan says and deciding "
        "nothing: " + ", ".join(found) + ".",
        "",
    ]


def resumed_lines(runs: Path) -> list[str]:
    """Every run that was stopped and resumed, or started again from 0, from the sweep's events (the plan)."""
    resumed, again = [], []
    for run in sorted(load_runs(runs), key=lambda r: (r.env, r.label, r.seed)):
        name = run.path.relative_to(runs).as_posix()
        every = json.loads((run.path / "config.json").read_text())["config"].get("checkpoint_every")
        points = stops(runs, name, int(every or Config().checkpoint_every))
        if points:
            resumed.append(f"{name} (from step {', '.join(f'{p:,}' for p in points)})")
        if fresh_starts(runs, name) > 1:
            again.append(name)
    lines = [
        "Runs stopped and resumed from a checkpoint, where each resume started the episode in progress afresh "
        "([reliability](../reliability.md)): " + ("; ".join(resumed) if resumed else "none") + ".",
    ]
    if again:
        lines.append("")
        lines.append(
            "Runs started again from step 0, their checkpoint gone with the machine that trained them (each run's "
            "records are those of its last start alone): " + "; ".join(again) + "."
        )
    return [*lines, ""]


def reproducibility_lines(runs: Path, earlier: Path, label: str) -> list[str]:
    """The plan's check: each earlier record against the study's run of the same task and seed, digit for digit
    but for the clocks (``first_difference``); it decides nothing."""
    if not earlier.is_dir():
        return []
    study = {(r.env, r.seed): r for r in load_runs(runs) if r.label == "sac" and r.finished}
    old = sorted((r for r in load_runs(earlier) if r.label == label), key=lambda r: (r.env, r.seed))
    same, differ, pending = [], [], []
    for r in old:
        mine = study.get((r.env, r.seed))
        if mine is None:
            pending.append(f"{r.env} seed {r.seed}")
        elif (where := first_difference(r.path, mine.path)) is None:
            same.append(f"{r.env} seed {r.seed}")
        else:
            differ.append(f"{r.env} seed {r.seed}: {where}")
    text = (
        f"Reproducibility (decides nothing): the study's SAC runs against the {len(old)} earlier records of the same "
        f"seeds at the same settings, without the bias diagnostic (`{earlier}`): "
    )
    if same or differ:
        text += (
            f"identical in every row of eval.csv and progress.csv but the clocks: {len(same)} of the "
            f"{len(same) + len(differ)} compared"
        )
        text += "." if not differ else "; the others part here: " + "; ".join(differ) + "."
    else:
        text += "none compared yet."
    if pending:
        text += " Not run yet: " + ", ".join(pending) + "."
    return [text, ""]


def video_lines(out: Path, videos: Path) -> list[str]:
    """Each task's DP-SAC agent playing, where its WebM exists: HTML, which the site plays inline."""
    found = [(env, videos / f"{env}.webm") for env in TASKS if (videos / f"{env}.webm").exists()]
    if not found:
        return []
    tags = " ".join(
        f'<video src="{os.path.relpath(v, out)}" title="{env}" width="240" autoplay loop muted playsinline></video>'
        for env, v in found
    )
    return [
        "Each task's DP-SAC agent (the seed with the median score; all of them: [trained agents](../trained.md)), "
        "up to 10 seconds from the initial state of its last evaluation's first episode:",
        "",
        tags,
        "",
    ]


def window_score(run: RunData) -> float | None:
    """The primary score: the mean of the run's evaluations in (75k, 100k]; None where it reached none."""
    inside = window_mask(run.steps, BUDGET, WINDOW)
    return float(run.returns[inside].mean()) if inside.any() else None


def compared(env: str, scored: dict[str, list[tuple[int, float]]], reps: int) -> dict[str, Any]:
    """DP-SAC against SAC on ``env`` from each label's (seed, score) pairs, as ``dpsac report`` compares them."""
    xs = {k: np.array([v for _, v in sorted(pairs)]) for k, pairs in scored.items()}
    return compare_values(
        env, "dpsac", "sac", BUDGET, (BUDGET, xs["dpsac"]), (BUDGET, xs["sac"]), reps, 0, WINDOW
    ).to_dict()


class Diverged(NamedTuple):
    comparisons: dict[str, dict[str, Any]]  # per task with a diverged run: the comparison that counts
    lowest: dict[str, dict[str, Any]]  # per task with a diverged run that reached no window: scored the lowest
    notes: list[str]


def diverged_comparisons(runs: Path, diverged: Path, reps: int) -> Diverged:
    """The plan's rule for the runs the trainer stopped as diverged (their records under ``diverged``): each is
    scored over the evaluations in the window it reached and joins its label's seeds; where one reached none,
    the task's verdict is given twice, without it and with it scored as the lowest primary score of any run of
    that task. Computed as ``dpsac report`` compares (``compare_values``, the same resamples and seed)."""
    if not diverged.is_dir():
        return Diverged({}, {}, [])
    stopped = sorted((r for r in load_runs(diverged) if r.state == "diverged"), key=lambda r: (r.env, r.label, r.seed))
    finished = [r for r in load_runs(runs) if r.finished]
    comparisons: dict[str, dict[str, Any]] = {}
    lowest: dict[str, dict[str, Any]] = {}
    notes = []
    for env in sorted({r.env for r in stopped}):
        scored: dict[str, list[tuple[int, float]]] = {"dpsac": [], "sac": []}
        for r in finished:
            score = window_score(r)
            if r.env == env and r.label in scored and score is not None:
                scored[r.label].append((r.seed, score))
        unscored = []
        for r in (r for r in stopped if r.env == env and r.label in scored):
            score = window_score(r)
            reached = int(window_mask(r.steps, BUDGET, WINDOW).sum())
            how = f"scored over the {reached} evaluation(s) it reached of (75k, 100k]" if reached else "no score"
            notes.append(f"{env}: seed {r.seed} of {display(r.label)} diverged at step {r.step:,} ({how})")
            if score is None:
                unscored.append(r)
            else:
                scored[r.label].append((r.seed, score))

        comparisons[env] = compared(env, scored, reps)
        if unscored:
            floor = min(v for k in scored for _, v in scored[k])
            extra: dict[str, list[tuple[int, float]]] = {}
            for r in unscored:
                extra.setdefault(r.label, []).append((r.seed, floor))
            lowest[env] = compared(env, {k: scored[k] + extra.get(k, []) for k in scored}, reps)
    return Diverged(comparisons, lowest, notes)


def diverged_lines(div: Diverged, where: Path) -> list[str]:
    if not div.notes:
        return []
    return [
        "Runs the trainer stopped as diverged (non-finite losses), which the plan counts as results: "
        + "; ".join(div.notes)
        + f". Their records are kept apart, in `{where}`, and were never trained again; the curves, the secondary "
        "score and the statistics across the tasks are of the finished runs alone.",
        "",
    ]


def page(
    runs: Path,
    out: Path,
    reps: int = REPS,
    videos: Path = VIDEOS,
    earlier: Path = EARLIER,
    diverged: Path = DIVERGED,
) -> tuple[str, list[str]]:
    """The page, and the landing page's block."""
    primary_summary = report(runs, out, WINDOW, reps)
    secondary_summary = report(runs, out / "at-budget", 0, reps)
    div = diverged_comparisons(runs, diverged, reps)
    primary, secondary = {**by_task(primary_summary), **div.comparisons}, by_task(secondary_summary)
    done = runs_done(primary_summary)
    complete = done + len(div.notes) == 2 * SEEDS * len(TASKS) and len(primary) == len(TASKS)
    lines = [
        "# Does DP-SAC beat SAC? The pre-registered study",
        "",
        answer(primary, primary_summary.get("aggregate"), complete, div.lowest),
        "",
        f"Each seed's score is its mean evaluation return over the evaluations in (75k, 100k] (10 deterministic "
        f"episodes each); mean ± S.D. across seeds (n); the difference is DP-SAC − SAC with its 95% stratified "
        f"bootstrap interval; {done} of {2 * SEEDS * len(TASKS)} runs done"
        + (f" and {len(div.notes)} diverged" if div.notes else "")
        + ". The plan, fixed before the first run: "
        "[plan.md](plan.md). The paper's columns are its Table 2 (1M steps, -v2 tasks), for scale only.",
        "",
        *table(primary, secondary, div.lowest),
        "",
        *diverged_lines(div, diverged),
        *p_values(primary),
        *resumed_lines(runs),
        *reproducibility_lines(runs, earlier, EARLIER_LABEL),
        "![Learning curves: mean over seeds, shaded the 95% bootstrap interval of the mean](curves.png)",
        "",
        "![Probability of improvement and aggregate IQM of normalised scores](aggregate.png)",
        "",
        *(
            ["![The bias diagnostic, each task divided by its mean |realised return|](bias.png)", ""]
            if (out / "bias.png").exists()
            else []
        ),
        *video_lines(out, videos),
        "The numbers and figures of this page, again from the records:",
        "",
        "```bash",
        "python experiments/study_report.py docs/study/runs --out docs/study --readme README.md",
        "```",
        "",
        "which runs `dpsac report docs/study/runs --out docs/study --budgets 100000 --compare dpsac:sac "
        "--compare-window 25000 --bootstrap-band` (the primary score; [compare.md](compare.md), "
        "[aggregate.md](aggregate.md), [bias.md](bias.md), `summary.json`) and the same without the window into "
        "`docs/study/at-budget/` (the secondary score). The runs themselves: `bash experiments/study.sh`.",
        "",
    ]
    write_verdicts(out / "summary.json", primary, div.lowest, complete)
    return "\n".join(lines), readme_block(primary, done, complete, div.lowest)


def write_verdicts(
    summary: Path, primary: dict[str, dict[str, Any]], lowest: dict[str, dict[str, Any]], complete: bool
) -> None:
    """The verdicts in the plan's words into the report's summary.json ("study"), beside its comparisons: per task,
    the comparison that counts (with its diverged runs, where any) and, where one reached no score, the second."""
    data = json.loads(summary.read_text())
    data["study"] = {
        "complete": complete,
        "tasks": {
            env: {"verdict": leader(c), "comparison": c, **({"lowest": lowest[env]} if env in lowest else {})}
            for env, c in sorted(primary.items())
        },
    }
    atomic_write_bytes(summary, (json.dumps(data, indent=2) + "\n").encode())


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", type=Path, nargs="?", default=Path("docs/study/runs"))
    p.add_argument("--out", type=Path, default=Path("docs/study"))
    p.add_argument("--reps", type=int, default=REPS, help=f"bootstrap resamples (default: {REPS}, the plan's)")
    p.add_argument("--readme", type=Path, help="also write the verdicts' table into this file, between its markers")
    p.add_argument("--videos", type=Path, default=VIDEOS, help=f"the agents' WebMs (default: {VIDEOS})")
    p.add_argument(
        "--earlier", type=Path, default=EARLIER, help=f"the reproducibility check's records (default: {EARLIER})"
    )
    p.add_argument("--diverged", type=Path, default=DIVERGED, help=f"the diverged runs' records (default: {DIVERGED})")
    ns = p.parse_args()
    try:
        if ns.readme is not None:
            check_readme(ns.readme)
        text, block = page(ns.runs, ns.out, ns.reps, ns.videos, ns.earlier, ns.diverged)
        if ns.readme is not None:
            write_readme(ns.readme, block)
    except ConfigError as e:
        raise SystemExit(f"study_report: {e}") from None
    readme = ns.out / "README.md"
    kept = readme.read_text().split(MARKER, 1)[1] if readme.exists() and MARKER in readme.read_text() else "\n"
    atomic_write_bytes(readme, (text + "\n" + MARKER + kept).encode())
    print(f"study_report: {readme}")


if __name__ == "__main__":
    main()
