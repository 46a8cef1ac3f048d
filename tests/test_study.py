"""`dpsac study`: a plan file checked in one line per mistake, its page, its cost and where its runs stand."""

from __future__ import annotations

import json
import os
import subprocess
from pathlib import Path

import pytest

from dpsac.cli import main
from dpsac.study import load_plan

REPO = Path(__file__).parents[1]
PLANS = {"100k": REPO / "docs/study/plan.toml", "1m": REPO / "docs/study/walker2d-1m/plan.toml"}

SMALL = """
[study]
question = "Does DP-SAC beat SAC on Pendulum-v1?"
records = "records"
root = "{root}"
[grid]
tasks = ["Pendulum-v1"]
seeds = [0, 1]
budget = 2000
settings = {{ eval_every = 500 }}
[labels.sac]
algo = "sac"
[labels.dpsac]
algo = "dpsac"
[compare]
variant = "dpsac"
baseline = "sac"
[scores]
primary = {{ kind = "window", steps = 1000 }}
"""


GIT_ID = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}


def _repo(tmp_path: Path, text: str = SMALL, commit: bool = True) -> Path:
    """A git repository holding ``text`` as its plan file, committed (or not)."""
    repo = tmp_path / "repo"
    repo.mkdir()
    subprocess.run(["git", "init", "-q", str(repo)], check=True)
    (repo / "plan.toml").write_text(text.format(root=tmp_path / "root"))
    if commit:
        git = ["git", "-C", str(repo)]
        subprocess.run([*git, "add", "plan.toml"], check=True)
        subprocess.run([*git, "commit", "-q", "-m", "plan"], check=True, env={**os.environ, **GIT_ID})
    return repo / "plan.toml"


def test_the_studies_plans_load_with_their_runs() -> None:
    assert load_plan(PLANS["100k"]).runs == 80 and len(load_plan(PLANS["100k"]).configs()) == 80
    plan = load_plan(PLANS["1m"])
    assert plan.runs == 10 and {c.total_steps for c in plan.configs()} == {1_000_000}
    first = plan.configs()[:2]
    assert [(c.seed, c.label, c.bias_episodes, c.checkpoint_every) for c in first] == [
        (0, "sac", 5, 10_000),
        (0, "dpsac", 5, 10_000),
    ]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (("[compare]", "[compare]\nwho = 1"), "[compare] has unknown keys ['who']"),
        (('kind = "window"', 'kind = "mean"'), "scores.primary.kind='mean' is invalid: must be one of window"),
        (("steps = 1000", "steps = 5000"), "scores.primary.steps=5000 is invalid: must be an integer in (0, 2000]"),
        (('algo = "sac"', 'algo = "sac"\nseed = 3'), "labels.sac.seed is set by the plan itself"),
        (('algo = "sac"', 'algo = "sac"\nnosuch = 3'), "labels.sac: unknown configuration key 'nosuch'"),
        (('algo = "sac"', 'algo = "sac"\ntau = 9'), "labels.sac: tau=9.0 is invalid: must be in (0, 1]"),
        (('algo = "sac"', 'algo = "ppo"'), "labels.sac: algo='ppo' is invalid: must be one of dpsac, sac, td3"),
        (('variant = "dpsac"', 'variant = "td3"'), "compare.variant='td3' is invalid: must be one of the labels"),
        (("seeds = [0, 1]", "seeds = [0, 0]"), "grid.seeds repeats a value"),
        (('tasks = ["Pendulum-v1"]', 'tasks = ["evil:Task"]'), "a plan file imports nothing"),
        (("budget = 2000", "budget = 0"), "grid.budget=0 is invalid: must be an integer >= 1"),
        (('tasks = ["Pendulum-v1"]', 'tasks = ["NoSuchTask-v0"]'), "grid.tasks: env='NoSuchTask-v0' is invalid"),
        (('tasks = ["Pendulum-v1"]', 'tasks = ["CartPole-v1"]'), "grid.tasks: env='CartPole-v1' is invalid: its"),
        (("[grid]", "[grid\n"), "is not a readable TOML file"),
    ],
    ids=lambda v: str(v)[:30],
)
def test_a_bad_plan_is_one_line(
    tmp_path: Path, change: tuple[str, str], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _repo(tmp_path, SMALL.replace(*change, 1))
    assert main(["study", "check", str(plan)]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err, err


def test_check_prints_the_runs_and_their_cost(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "check", str(PLANS["1m"]), "--rates-from", str(REPO / "docs/study/runs")]) == 0
    out = capsys.readouterr().out
    assert "runs: 10 = 1 task x 2 labels (sac, dpsac) x 5 seeds, 1,000,000 steps each; dpsac against sac" in out
    assert "core-hours" in out and "Walker2d-v5 dpsac's recorded runs (10)" in out, out


def test_a_plan_without_measured_rates_says_how_to_measure(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _repo(tmp_path)
    assert main(["study", "check", str(plan), "--rates-from", str(tmp_path)]) == 0
    assert "no measured rate for dpsac, sac" in capsys.readouterr().out


def test_the_plan_page_is_written_once(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _repo(tmp_path)
    assert main(["study", "plan", str(plan)]) == 0
    page = (plan.parent / "plan.md").read_text()
    assert page.startswith("# The plan: Does DP-SAC beat SAC on Pendulum-v1?")
    assert "each seed's mean evaluation return over (1,000, 2,000]" in page and "**dpsac ahead**" in page
    capsys.readouterr()
    assert main(["study", "plan", str(plan)]) == 2
    assert "a plan page is written once" in capsys.readouterr().err


def test_a_repository_without_a_commit_has_no_code_to_pin(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["study", "plan", str(_repo(tmp_path, commit=False))]) == 2
    assert "has no commit yet" in capsys.readouterr().err


def test_status_reads_the_records_and_the_runs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _repo(tmp_path)
    done = plan.parent / "records" / "Pendulum-v1" / "sac" / "seed_0"
    done.mkdir(parents=True)
    (done / "status.json").write_text(json.dumps({"state": "done", "step": 2000}))
    running = tmp_path / "root" / "runs" / "Pendulum-v1" / "dpsac" / "seed_0"
    running.mkdir(parents=True)
    stopped = {
        "state": "interrupted",
        "step": 700,
        "total_steps": 2000,
        "train_time_s": 70.0,
        "steps_with_updates": 1500,
    }
    (running / "status.json").write_text(json.dumps(stopped))
    assert main(["study", "status", str(plan), "--rates-from", str(REPO / "docs/study/runs")]) == 0
    out = capsys.readouterr().out
    assert "Pendulum-v1/sac/seed_0" in out and "done (committed)" in out
    assert "Pendulum-v1/dpsac/seed_0" in out and "interrupted" in out and "700/2,000" in out
    assert "1 of 4 runs done and committed; 3 to go" in out
    # the run under way at its own rate, the others at the recorded runs' (none of Pendulum-v1: their algorithm's)
    assert "Pendulum-v1/dpsac/seed_0 so far" in out and "sac's recorded runs on other tasks" in out, out


def test_report_gives_the_100k_studys_verdicts_to_the_digit_from_its_records(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    committed = json.loads((REPO / "docs/study/summary.json").read_text())["study"]["tasks"]
    out = tmp_path / "report"
    assert main(["study", "report", str(PLANS["100k"]), "--out", str(out), "--no-figures"]) == 0
    got = json.loads((out / "summary.json").read_text())["study"]
    assert got["complete"] and not got["interim"] and got["runs_done"] == 80
    for env, task in committed.items():
        assert got["tasks"][env]["verdict"] == task["verdict"], env
        assert got["tasks"][env]["comparison"]["mean_difference"] == task["comparison"]["mean_difference"], env
    page = (out / "README.md").read_text()
    # the study's answer as its first page (experiments' script, before the command) gave it, to the digit shown
    for verdict in (
        "Ant-v5: DP-SAC ahead (+59 [+3, +115])",
        "HalfCheetah-v5: no difference shown (-5 [-305, +279])",
        "Hopper-v5: no difference shown (+252 [-226, +778])",
        "Walker2d-v5: SAC ahead (-214 [-395, -29])",
        "P(DP-SAC > SAC) = 0.53 [0.41, 0.65], no difference shown",
    ):
        assert verdict in page, verdict
    assert "Interim" not in page
    assert "Walker2d-v5: DP-SAC behind" not in page and "Walker2d-v5: SAC ahead (-214 [-395, -29])" in page


def test_report_refuses_to_judge_before_every_run_is_done(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a plan of its own: the 1M study's records grow while it runs, and this must hold at any stage of it
    assert main(["study", "report", str(_repo(tmp_path)), "--no-figures"]) == 2
    err = capsys.readouterr().err.strip()
    assert "0 of 4 planned runs are done (Pendulum-v1/sac/seed_0 is not)" in err and "--interim" in err
    assert "\n" not in err


def test_an_interim_report_says_so_on_every_page_it_writes(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    import shutil

    text = SMALL.replace('tasks = ["Pendulum-v1"]', 'tasks = ["Hopper-v5"]').replace(
        "seeds = [0, 1]", "seeds = [0, 1, 2, 10]"
    )
    text = text.replace("budget = 2000", "budget = 100000").replace("steps = 1000", "steps = 25000")
    plan = _repo(tmp_path, text.replace('records = "records"', 'records = "runs"'))
    for label in ("sac", "dpsac"):
        for seed in (0, 1, 2):  # seed 10 has not run yet
            src = REPO / "docs/study/runs/Hopper-v5" / label / f"seed_{seed}"
            shutil.copytree(src, plan.parent / "runs" / "Hopper-v5" / label / f"seed_{seed}")
    assert main(["study", "report", str(plan), "--no-figures"]) == 2
    assert "6 of 8 planned runs are done (Hopper-v5/sac/seed_10 is not)" in capsys.readouterr().err
    assert main(["study", "report", str(plan), "--no-figures", "--interim"]) == 0
    out = plan.parent / "report"
    for page in ("README.md", "compare.md", "table.md"):
        assert (out / page).read_text().count("Interim: 6 of 8 planned runs are done") == 1, page
    study = json.loads((out / "summary.json").read_text())["study"]
    assert study["interim"] and not study["complete"] and study["tasks"]["Hopper-v5"]["verdict"]
