"""A study's results page from its committed records alone, by its plan's analysis: each task's verdict on the
primary score first, then the table with the secondary scores beside it, the curve's story, the curves and the
bias panels where recorded, the runs that diverged, resumed or started again, and summary.json with the
verdicts; optionally the verdicts' block of a landing page. Never before every planned run is done, unless asked
for an interim look, which every page it writes then says."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np

from dpsac import runs
from dpsac.config import Config, ConfigError
from dpsac.report.compare import signed_interval
from dpsac.report.history import fresh_starts, stops
from dpsac.report.load import RunData, load_runs, read_config
from dpsac.report.stats import Stat, display
from dpsac.runs.reading import json_field, read_text
from dpsac.study.plan import Score, StudyPlan
from dpsac.study.records import committed, diverged_dir
from dpsac.study.scores import score_of, verdicts

# in an existing results page, this line and all after it are the user's, kept as they are
HAND = "<!-- Everything below this line is written by hand; dpsac study report keeps it. -->"
FIGURES = (  # the report's figures, where it drew them
    ("curves.png", "The curves: each label's mean evaluation return over its seeds, shaded its 95% bootstrap band"),
    ("aggregate.png", "Across the tasks: the probability of improvement and the aggregate IQM of normalised scores"),
    ("bias.png", "The bias diagnostic through the runs, each task divided by its mean |realised return|"),
)


def readme_markers(plan: StudyPlan) -> tuple[str, str]:
    """The lines between which `--readme` writes the verdicts' block in a landing page."""
    from dpsac.study import repository

    name = plan.path.resolve().relative_to(repository(plan).resolve()).as_posix()  # however the path was given
    return f"<!-- {name}: dpsac study report --readme writes from here -->", "<!-- to here -->"


def _records_done(plan: StudyPlan, records: Path) -> tuple[int, list[str]]:
    """How many planned runs have finished (or diverged) records, and the names of those that have none yet."""
    names = [runs.run_dir_for(".", cfg).as_posix() for cfg in plan.configs()]
    missing = [name for name in names if not committed(records, name)]
    return plan.runs - len(missing), missing


def _options(plan: StudyPlan, figures: bool) -> Any:
    from dpsac.report import ReportOptions
    from dpsac.report.compare import LEVEL, PERMUTATIONS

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


def _ms(s: dict[str, Any]) -> str:
    """A Stat as summary.json holds it: "mean ± S.D. (n)", the S.D. left out where there is none (one seed)."""
    return f"{s['mean']:.0f}" + ("" if s["sd"] is None else f" ± {s['sd']:.0f}") + f" ({s['n']})"


def _stat(c: dict[str, Any], side: str) -> str:
    return _ms(c[f"{side}_stat"])


def _interval(c: dict[str, Any]) -> str:
    return signed_interval(c["mean_difference"])


def _score_table(plan: StudyPlan, scored: dict[str, dict[str, Any]], score: Score) -> list[str]:
    v, b = display(plan.variant), display(plan.baseline)
    lines = [
        f"| task | {b}, mean ± S.D. (n) | {v}, mean ± S.D. (n) | {v} − {b} [95% CI] | IQM ratio [95% CI] | p "
        "| verdict |",
        "|---|---|---|---|---|---|---|",
    ]
    for env in plan.tasks:
        if env not in scored:
            lines.append(f"| {env} | not every label scored yet | | | | | |")
            continue
        c = scored[env]["comparison"]
        r, ci = c["iqm_ratio"], c["iqm_ratio_ci"]
        ratio = "-" if r is None else f"{r:.2f} [{ci['low']:.2f}, {ci['high']:.2f}]"
        lines.append(
            f"| {env} | {_stat(c, 'b')} | {_stat(c, 'a')} | {_interval(c)} | {ratio} | {c['iqm_permutation_p']:.2f} "
            f"| {scored[env]['verdict']} |"
        )
    return [f"**{score.describe(plan.budget)[0].upper()}{score.describe(plan.budget)[1:]}**:", "", *lines, ""]


def _story(plan: StudyPlan, all_runs: list[RunData]) -> list[str]:
    """Each label's mean ± S.D. across seeds at the plan's story steps: the curve's story, deciding nothing."""
    if not plan.story:
        return []
    head = "| task | label | " + " | ".join(f"{s:,}" for s in plan.story) + " |"
    lines = [head, "|---|---|" + "---|" * len(plan.story)]
    for env in plan.tasks:
        for label in plan.labels:
            cells = []
            for step in plan.story:
                xs = [
                    x
                    for r in all_runs
                    if r.env == env
                    and r.label == label
                    and (x := score_of(r, Score("at", step), plan.budget)) is not None
                ]
                cells.append(_ms(Stat.of(np.array(xs)).to_dict()) if xs else "-")
            lines.append(f"| {env} | {display(label)} | " + " | ".join(cells) + " |")
    return [
        "The curve's story, deciding nothing: each label's evaluation return at these steps, mean ± S.D. (seeds):",
        "",
        *lines,
        "",
    ]


def _history(plan: StudyPlan, records: Path, all_runs: list[RunData]) -> list[str]:
    """The runs stopped and resumed from a checkpoint, and those started again from step 0 (the plan's rules)."""
    resumed, again = [], []
    for run in sorted(all_runs, key=lambda r: (r.env, r.label, r.seed)):
        base = records if run.path.is_relative_to(records) else diverged_dir(records)
        name = run.path.relative_to(base).as_posix()
        path = run.path / "config.json"
        config = read_config(path) or {}
        every = json_field(config, "config.checkpoint_every", int, path) or Config().checkpoint_every
        points = stops(base, name, every)
        if points:
            resume = json_field(config, "derived.resume", str, path) or "fresh-episode"
            how = "its episode in progress going on" if resume == "exact" else "a fresh episode each time"
            resumed.append(f"{name} (from step {', '.join(f'{p:,}' for p in points)}; {how})")
        if fresh_starts(base, name) > 1:
            again.append(name)
    lines = ["Runs stopped and resumed from a checkpoint: " + ("; ".join(resumed) if resumed else "none") + "."]
    if again:
        lines += ["", "Runs started again from step 0, their checkpoint lost: " + "; ".join(again) + "."]
    return [*lines, ""]


def _diverged_lines(primary: dict[str, dict[str, Any]]) -> list[str]:
    notes = [n for task in primary.values() for n in task["diverged"]]
    if not notes:
        return []
    twice = [env for env, task in primary.items() if "lowest" in task]
    lines = [
        "Runs the trainer stopped as diverged, which the plan counts as results, never trained again: "
        + "; ".join(notes)
        + "."
    ]
    for env in twice:
        low = primary[env]["lowest"]
        lines.append(
            f"On {env} a diverged run reached no score: with it scored as the task's lowest score, "
            f"{low['verdict']} ({_interval(low['comparison'])})."
        )
    return [*lines, ""]


def across(plan: StudyPlan, summary: dict[str, Any]) -> dict[str, Any] | None:
    """Across the tasks: P(variant > baseline) with its interval, and its verdict by the same rule against 0.5."""
    if len(plan.tasks) < 2:
        return None
    found = [
        e
        for e in (summary.get("aggregate") or {}).get("probability_of_improvement", [])
        if (e["x"], e["y"]) == (plan.variant, plan.baseline)
    ]
    if not found:
        return None
    p, (lo, hi) = found[0]["p"], found[0]["ci95"]
    v, b = display(plan.variant), display(plan.baseline)
    verdict = f"{v} ahead" if lo > 0.5 else f"{b} ahead" if hi < 0.5 else "no difference shown"
    return {"p": p, "ci95": [lo, hi], "verdict": verdict, "text": f"P({v} > {b}) = {p:.2f} [{lo:.2f}, {hi:.2f}]"}


def _readme_block(
    plan: StudyPlan, primary: dict[str, dict[str, Any]], over: dict[str, Any] | None, done: int, page: str
) -> list[str]:
    """The landing page's verdicts: a sentence, then the primary score's table, then the link to the study."""
    v, b = display(plan.variant), display(plan.baseline)
    first = f"At {plan.budget:,} steps" if done == plan.runs else f"So far ({done} of {plan.runs} runs done)"
    lines = [
        f"{first}, by the plan's rule on {plan.primary.describe(plan.budget)}"
        + (f"; across the tasks {over['text']}, {over['verdict']}" if over else "")
        + ":",
        "",
        f"| task | {b}, mean ± S.D. (n) | {v}, mean ± S.D. (n) | {v} − {b} [95% CI] | verdict |",
        "|---|---|---|---|---|",
    ]
    for env in plan.tasks:
        t = primary.get(env)
        if t is None:
            lines.append(f"| {env} | not scored yet | | | |")
            continue
        c = t["comparison"]
        lines.append(f"| {env} | {_stat(c, 'b')} | {_stat(c, 'a')} | {_interval(c)} | {t['verdict']} |")
    return [*lines, "", f"The table in full, the curves and the plan fixed in advance: [the study]({page})."]


def _markers_in(path: Path, plan: StudyPlan) -> str:
    """``path``'s text, refused in one line where it lacks the plan's markers."""
    start, end = readme_markers(plan)
    text = read_text(path) if path.is_file() else ""
    if start not in text or end not in text.split(start, 1)[1]:
        raise ConfigError(f"readme={str(path)!r} is invalid: it lacks the lines {start!r} and {end!r}")
    return text


def write_readme(path: Path, plan: StudyPlan, block: list[str]) -> None:
    """The verdicts' block between the plan's markers in ``path``, the rest of the file as it was."""
    start, end = readme_markers(plan)
    head, rest = _markers_in(path, plan).split(start, 1)
    runs.atomic_write_bytes(
        path, (head + start + "\n" + "\n".join(block) + "\n" + end + rest.split(end, 1)[1]).encode()
    )


def study_report(
    plan: StudyPlan, records: Path, out: Path, interim: bool, figures: bool = True, readme: Path | None = None
) -> dict[str, Any]:
    """The results page (README.md), the report's files and summary.json with the verdicts, into ``out``."""
    from dpsac.report import make_report

    done, missing = _records_done(plan, records)
    if missing and not interim:
        raise ConfigError(
            f"{done} of {plan.runs} planned runs are done ({missing[0]} is not): a study is judged once every run "
            "is; --interim writes an interim look, marked so on every page"
        )
    if readme is not None:
        _markers_in(readme, plan)  # before anything is computed
    summary = make_report(records, out, _options(plan, figures))
    diverged = diverged_dir(records)
    all_runs = load_runs(records) + (load_runs(diverged) if diverged.is_dir() and any(diverged.iterdir()) else [])
    primary = verdicts(plan, all_runs, plan.primary)
    over = across(plan, summary)
    secondary = [(s, verdicts(plan, all_runs, s)) for s in plan.secondary]
    banner = [f"**Interim: {done} of {plan.runs} planned runs are done; nothing here is the study's answer.**", ""]
    answer = "; ".join(f"{env}: {t['verdict']} ({_interval(t['comparison'])})" for env, t in sorted(primary.items()))
    bias = [f for f in summary["files"] if f == "bias.md"]
    lines = [
        f"# {plan.question}",
        "",
        *(banner if missing else []),
        f"By the plan's rule ([plan.md](plan.md)), on {plan.primary.describe(plan.budget)}, {display(plan.variant)} − "
        f"{display(plan.baseline)} with its 95% stratified bootstrap interval: {answer or 'no task scored yet'}.",
        "",
        *_score_table(plan, primary, plan.primary),
        *(
            line
            for s, scored in secondary
            for line in ["Reported beside it, deciding nothing.", "", *_score_table(plan, scored, s)]
        ),
        *([f"Across the tasks: {over['text']}, {over['verdict']} (the plan's rule against 0.5).", ""] if over else []),
        *_story(plan, all_runs),
        *(f"![{alt}]({name})\n" for name, alt in FIGURES if name in summary["files"]),
        *(["The bias diagnostic through the runs, in numbers: [bias.md](bias.md).", ""] if bias else []),
        *_diverged_lines(primary),
        *_history(plan, records, all_runs),
        "The comparison in full: [compare.md](compare.md); every number: `summary.json`.",
        "",
        "From the records alone, again:",
        "",
        "```bash",
        f"dpsac study report {plan.path}"
        + ("" if out == plan.path.parent / "report" else f" --out {out}")
        + (f" --readme {readme}" if readme is not None else "")
        + (" --interim" if missing else ""),
        "```",
        "",
    ]
    summary["study"] = {
        "complete": not missing,
        "interim": bool(missing),
        "runs_done": done,
        "runs": plan.runs,
        "primary": plan.primary.describe(plan.budget),
        "tasks": primary,
        "across": over,
        "secondary": [{"score": s.describe(plan.budget), "tasks": scored} for s, scored in secondary],
    }
    old = read_text(out / "README.md") if (out / "README.md").is_file() else ""  # its hand-written part is kept
    hand = old[old.index(HAND) :] if HAND in old else ""
    runs.atomic_write_bytes(out / "summary.json", (json.dumps(summary, indent=2) + "\n").encode())
    runs.atomic_write_bytes(out / "README.md", ("\n".join(lines) + ("\n" + hand if hand else "")).encode())
    if missing:  # the report's own pages say it too, so that none of them is read as the answer
        for name in summary["files"]:
            if name.endswith(".md"):
                page = out / name
                runs.atomic_write_bytes(page, ("\n".join(banner) + "\n" + page.read_text()).encode())
    if readme is not None:
        page = os.path.relpath((out / "README.md").resolve(), readme.resolve().parent)
        write_readme(readme, plan, _readme_block(plan, primary, over, done, Path(page).as_posix()))
    return summary
