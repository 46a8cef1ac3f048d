"""`dpsac study report` on hand-made records: the verdict rule (ahead, behind, no difference shown), every score
kind, the diverged runs scored by what they reached (and the verdict twice where one reached nothing), the
verdicts' block of a landing page, and the runs resumed or started again."""

from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import pytest

from dpsac.cli import main
from dpsac.report.load import read_run
from dpsac.study import load_plan
from dpsac.study.plan import Score
from dpsac.study.scores import score_of
from test_study import _repo

REPO = Path(__file__).parents[1]
SEEDS = (0, 1, 2, 3, 4)

# DP-SAC ahead by 1000 on every seed
AHEAD: dict[str, list[float]] = {"sac": [100, 110, 120, 130, 140], "dpsac": [1100, 1110, 1120, 1130, 1140]}

PLAN = """
[study]
question = "Does DP-SAC beat SAC on Hopper-v5 at 100k?"
records = "runs"
root = "{root}"
[grid]
tasks = ["Hopper-v5"]
seeds = [0, 1, 2, 3, 4]
budget = 100000
[labels.sac]
algo = "sac"
[labels.dpsac]
algo = "dpsac"
[compare]
variant = "dpsac"
baseline = "sac"
[scores]
primary = {{ kind = "window", steps = 25000 }}
secondary = [{{ kind = "max" }}, {{ kind = "at", steps = 50000 }}]
story = [50000]
[statistics]
normalise = "none"
bootstrap_reps = 200
"""


def _records(plan: Path, returns: dict[str, list[float]]) -> Path:
    """The 100k study's Hopper-v5 records of seeds 0-4, each evaluation's return set to its label's value for
    that seed (plus the step / 1,000, so that the maximum is the last evaluation)."""
    records = plan.parent / "runs"
    for label, values in returns.items():
        for seed, value in zip(SEEDS, values, strict=True):
            src = REPO / "docs/study/runs/Hopper-v5" / label / f"seed_{seed}"
            dest = records / "Hopper-v5" / label / f"seed_{seed}"
            shutil.copytree(src, dest)
            rows = list(csv.DictReader((dest / "eval.csv").open()))
            for row in rows:
                row["return_mean"] = str(value + int(row["step"]) / 1000)
            with (dest / "eval.csv").open("w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=list(rows[0]))
                w.writeheader()
                w.writerows(rows)
    return records


@pytest.mark.parametrize(
    ("sac", "dpsac", "verdict"),
    [
        ([100, 110, 120, 130, 140], [1100, 1110, 1120, 1130, 1140], "DP-SAC ahead"),
        ([1100, 1110, 1120, 1130, 1140], [100, 110, 120, 130, 140], "SAC ahead"),
        ([100, 900, 300, 700, 500], [500, 300, 700, 100, 900], "no difference shown"),
    ],
)
def test_the_verdict_rule_on_hand_made_records(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], sac: list[float], dpsac: list[float], verdict: str
) -> None:
    plan = _repo(tmp_path, PLAN)
    _records(plan, {"sac": sac, "dpsac": dpsac})
    assert main(["study", "report", str(plan), "--no-figures"]) == 0
    assert f"Hopper-v5: {verdict}" in capsys.readouterr().out
    study = json.loads((plan.parent / "report/summary.json").read_text())["study"]
    c = study["tasks"]["Hopper-v5"]["comparison"]
    # each seed's window score: its evaluations in (75k, 100k] are value + 80..100 (step / 1000): mean value + 90
    assert c["a_stat"]["mean"] == pytest.approx(sum(dpsac) / 5 + 90) and c["b_stat"]["mean"] == pytest.approx(
        sum(sac) / 5 + 90
    )
    maximum, at_50k = study["secondary"]
    assert maximum["tasks"]["Hopper-v5"]["comparison"]["a_stat"]["mean"] == pytest.approx(sum(dpsac) / 5 + 100)
    assert at_50k["tasks"]["Hopper-v5"]["comparison"]["a_stat"]["mean"] == pytest.approx(sum(dpsac) / 5 + 50)
    page = (plan.parent / "report/README.md").read_text()
    assert "Reported beside it, deciding nothing." in page and "| Hopper-v5 | DP-SAC |" in page  # the story


def test_each_score_kind_of_one_run() -> None:
    runs = REPO / "docs/study/runs"
    run = read_run(runs / "Hopper-v5/sac/seed_0", runs)
    assert score_of(run, Score("at-budget"), 100_000) == pytest.approx(float(run.returns[-1]))
    assert score_of(run, Score("max"), 100_000) == pytest.approx(float(run.returns.max()))
    assert score_of(run, Score("at", 50_000), 100_000) == pytest.approx(
        float(run.returns[list(run.steps).index(50_000)])
    )
    assert score_of(run, Score("window", 25_000), 100_000) == pytest.approx(float(run.returns[-5:].mean()))
    assert score_of(run, Score("window", 25_000), 200_000) is None  # no evaluation in (175k, 200k]


def _diverge(records: Path, name: str, at: int) -> None:
    """Moves run ``name`` to diverged/ beside the records, as the trainer's stop at step ``at`` leaves it."""
    dest = records.parent / "diverged" / name
    shutil.move(records / name, dest)
    rows = [r for r in csv.DictReader((dest / "eval.csv").open()) if int(r["step"]) <= at]
    with (dest / "eval.csv").open("w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    status = json.loads((dest / "status.json").read_text())
    (dest / "status.json").write_text(json.dumps({**status, "state": "diverged", "step": at}))


def test_a_diverged_run_is_scored_by_what_it_reached_and_twice_where_it_reached_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _repo(tmp_path, PLAN)
    records = _records(plan, AHEAD)
    _diverge(records, "Hopper-v5/dpsac/seed_1", 85_000)  # reached 80k and 85k of (75k, 100k]
    _diverge(records, "Hopper-v5/dpsac/seed_3", 60_000)  # reached none of it
    assert main(["study", "report", str(plan), "--no-figures"]) == 0
    task = json.loads((plan.parent / "report/summary.json").read_text())["study"]["tasks"]["Hopper-v5"]
    a = task["comparison"]["a_stat"]
    assert a["n"] == 4 and a["mean"] == pytest.approx((1100 + 90 + 1110 + 82.5 + 1120 + 90 + 1140 + 90) / 4)
    low = task["lowest"]["comparison"]["a_stat"]
    assert low["n"] == 5 and low["mean"] == pytest.approx((a["mean"] * 4 + 100 + 90) / 5)  # the task's lowest score
    page = (plan.parent / "report/README.md").read_text()
    assert "Hopper-v5: seed 1 of dpsac diverged at step 85,000 (scored by the evaluations it reached)" in page
    assert "seed 3 of dpsac diverged at step 60,000 (no score: it reached none)" in page
    assert "with it scored as the task's lowest score, DP-SAC ahead" in page


def test_the_readme_block_is_written_between_the_plans_markers(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _repo(tmp_path, PLAN)
    _records(plan, AHEAD)
    readme = plan.parent / "README.md"
    readme.write_text("# A project\n\nbefore\n")
    assert main(["study", "report", str(plan), "--no-figures", "--readme", str(readme)]) == 2
    assert "it lacks the lines '<!-- " in capsys.readouterr().err and not (plan.parent / "report").exists()
    start = "<!-- plan.toml: dpsac study report --readme writes from here -->"  # the plan's path in its repository
    readme.write_text(f"# A project\n\n{start}\nold\n<!-- to here -->\n\nafter\n")
    assert main(["study", "report", str(plan), "--no-figures", "--readme", str(readme)]) == 0
    text = readme.read_text()
    assert (
        text.startswith(f"# A project\n\n{start}\nAt 100,000 steps, by the plan's rule on each seed's mean")
        and "old" not in text
    )
    assert "| Hopper-v5 | 210 ± 16 (5) | 1210 ± 16 (5) | +1000 [" in text and "[the study](report/README.md)." in text
    assert text.endswith("<!-- to here -->\n\nafter\n")


def test_the_hand_written_part_of_a_results_page_is_kept(tmp_path: Path) -> None:
    from dpsac.study.report import HAND

    plan = _repo(tmp_path, PLAN)
    _records(plan, AHEAD)
    page = plan.parent / "report" / "README.md"
    page.parent.mkdir()
    page.write_text(f"an old answer\n\n{HAND}\n\n## What it means\n\nwords\n")
    assert main(["study", "report", str(plan), "--no-figures"]) == 0
    text = page.read_text()
    assert "an old answer" not in text and "Hopper-v5: DP-SAC ahead" in text
    assert text.endswith(f"\n{HAND}\n\n## What it means\n\nwords\n")


def test_the_1m_studys_plan_names_its_scores() -> None:
    plan = load_plan(REPO / "docs/study/walker2d-1m/plan.toml")
    assert [s.kind for s in (plan.primary, *plan.secondary)] == ["window", "max", "at-budget"]


def test_a_readme_or_results_page_that_is_not_text_is_one_line_and_left_as_it_is(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _repo(tmp_path, PLAN)
    _records(plan, AHEAD)
    readme = plan.parent / "README.md"
    readme.write_bytes(b"# A project\n\xff\n")
    assert main(["study", "report", str(plan), "--no-figures", "--readme", str(readme)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"dpsac: error: {readme} is damaged: byte 12 (0xff) is not UTF-8 text") and "\n" not in err
    assert readme.read_bytes() == b"# A project\n\xff\n"
    page = plan.parent / "report" / "README.md"
    page.parent.mkdir()
    page.write_bytes(b"an old answer \xff\n")  # its hand-written part cannot be found, so it is not overwritten
    assert main(["study", "report", str(plan), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"dpsac: error: {page} is damaged: byte 14 (0xff)") and "\n" not in err
    assert page.read_bytes() == b"an old answer \xff\n"
