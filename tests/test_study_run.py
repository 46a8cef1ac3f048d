"""`dpsac study run`: its refusals (a plan not committed, changed since it was committed or since the study's
first run), the plan's grid as the sweep's options, and a small study run end to end from a clone of the
project, its records and log committed, then judged by `dpsac study report`."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from dpsac.cli import main
from dpsac.config import ConfigError
from dpsac.study import load_plan
from dpsac.study.run import code_commit, first_run, sweep_args

REPO = Path(__file__).parents[1]
GIT_ID = {"GIT_AUTHOR_NAME": "t", "GIT_AUTHOR_EMAIL": "t@t", "GIT_COMMITTER_NAME": "t", "GIT_COMMITTER_EMAIL": "t@t"}

PLAN = """
[study]
question = "Does DP-SAC with the max-logp rule beat SAC on two small tasks?"
records = "study/runs"
root = "{root}"
workers = 2
[grid]
tasks = {tasks}
seeds = {seeds}
budget = {budget}
settings = {{ exploration_steps = 100, batch_size = 32, hidden = [16, 16], eval_every = 100, eval_episodes = 1 }}
[labels.sac]
algo = "sac"
[labels.maxlogp]
algo = "dpsac"
select = "max-logp"
[compare]
variant = "maxlogp"
baseline = "sac"
[scores]
primary = {{ kind = "window", steps = 200 }}
[statistics]
normalise = "none"
"""


def _git(repo: Path, *args: str) -> str:
    return subprocess.run(
        ["git", "-C", str(repo), *args], check=True, capture_output=True, text=True, env={**os.environ, **GIT_ID}
    ).stdout


def _plan(repo: Path, root: Path, tasks: str = '["Pendulum-v1"]', seeds: str = "[0, 1]", budget: int = 300) -> Path:
    path = repo / "study" / "plan.toml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(PLAN.format(root=root, tasks=tasks, seeds=seeds, budget=budget))
    return path


@pytest.fixture()
def repo(tmp_path: Path) -> Path:
    out = tmp_path / "repo"
    subprocess.run(["git", "init", "-q", str(out)], check=True)
    (out / "README.md").write_text("a repository\n")
    _git(out, "add", "README.md")
    _git(out, "commit", "-q", "-m", "start")
    return out


def _commit_plan(repo: Path, plan: Path) -> None:
    assert main(["study", "plan", str(plan)]) == 0
    _git(repo, "add", "study")
    _git(repo, "commit", "-q", "-m", "the plan")


def test_a_plan_not_committed_is_refused_in_one_line(
    repo: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _plan(repo, tmp_path / "root")
    assert main(["study", "run", str(plan)]) == 2
    assert "'study/plan.toml' is not committed: commit the plan file and its page" in capsys.readouterr().err
    _git(repo, "add", "study/plan.toml")
    _git(repo, "commit", "-q", "-m", "the plan file alone")
    assert main(["study", "run", str(plan)]) == 2
    err = capsys.readouterr().err
    assert "'study/plan.md' does not exist: write the plan's page with `dpsac study plan`" in err
    assert len(err.strip().splitlines()) == 1 and not (tmp_path / "root").exists()


def test_a_plan_changed_since_its_commit_is_refused(
    repo: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _plan(repo, tmp_path / "root")
    _commit_plan(repo, plan)
    plan.write_text(plan.read_text().replace("seeds = [0, 1]", "seeds = [0, 1, 2]"))
    assert main(["study", "run", str(plan)]) == 2
    assert "'study/plan.toml' differs from its commit: a plan is fixed before its runs" in capsys.readouterr().err


def test_a_plan_changed_after_the_first_run_is_refused_even_committed(
    repo: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    plan = _plan(repo, tmp_path / "root")
    _commit_plan(repo, plan)
    loaded = load_plan(plan)
    assert code_commit(loaded, repo) == _git(repo, "rev-parse", "HEAD").strip()  # the commit that fixed the plan
    (tmp_path / "root").mkdir()
    first = first_run(tmp_path / "root", loaded, code_commit(loaded, repo))  # as the first run records it
    _git(repo, "add", "study/started.json")
    _git(repo, "commit", "-q", "-m", "the first run's record, as the records' commits carry it")
    plan.write_text(plan.read_text().replace("budget = 300", "budget = 400"))
    _git(repo, "commit", "-q", "-am", "a changed plan")
    for root in (tmp_path / "root", tmp_path / "a-new-machine"):  # the record is the repository's, not the root's
        if root.name != "root":
            plan.write_text(plan.read_text().replace(str(tmp_path / "root"), str(root)))
            _git(repo, "commit", "-q", "-am", "the plan on another root")
        assert main(["study", "run", str(plan)]) == 2
        err = capsys.readouterr().err
        assert f"the plan file changed since the study's first run ({first['started']};" in err
        assert "a changed plan is a new study" in err


def test_a_root_inside_the_work_tree_is_refused(repo: Path, capsys: pytest.CaptureFixture[str]) -> None:
    plan = _plan(repo, repo / "inside")
    _commit_plan(repo, plan)
    assert main(["study", "run", str(plan)]) == 2
    assert "is inside the work tree: a study trains outside it" in capsys.readouterr().err


def test_the_grid_goes_to_the_sweep_as_algos_or_as_variants_naming_their_algo(repo: Path, tmp_path: Path) -> None:
    plan = load_plan(_plan(repo, tmp_path / "root"))
    args = sweep_args(plan)
    assert args[: args.index("--variants")] == ["--algos", "sac", "dpsac", "--envs", "Pendulum-v1", "--seeds", "0", "1"]
    assert args[args.index("--variants") + 1 : args.index("--variants") + 3] == [
        "sac=algo=sac",
        "maxlogp=algo=dpsac,select=max-logp",
    ]
    assert "hidden=16,16" in args and args[-2:] == ["--set", "total_steps=300"]
    # the studies' plans: each label an algorithm under its own name, as the sweeps of their commits read them
    walker = sweep_args(load_plan(REPO / "docs/study/walker2d-1m/plan.toml"))
    assert "--variants" not in walker and walker[:3] == ["--algos", "sac", "dpsac"]
    assert walker[-6:] == [
        "--set",
        "bias_episodes=5",
        "--set",
        "checkpoint_every=10000",
        "--set",
        "total_steps=1000000",
    ]


@pytest.mark.slow
def test_a_study_runs_end_to_end_from_a_clone_and_commits_its_records(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    if not (REPO / ".git").exists():
        pytest.fail("the end-to-end study clones the project's repository: run the tests from a git checkout")
    repo = tmp_path / "repo"
    subprocess.run(["git", "clone", "-q", str(REPO), str(repo)], check=True)
    root = tmp_path / "root"
    plan = _plan(repo, root, tasks='["Pendulum-v1", "InvertedPendulum-v5"]', seeds="[0, 1, 2]")
    _commit_plan(repo, plan)
    for key, value in GIT_ID.items():  # the records' commits
        monkeypatch.setenv(key, value)
    monkeypatch.chdir(repo)  # the plan named as a user names it, from the repository
    argv = ["study", "run", "study/plan.toml", "--python", sys.executable]
    assert main(argv) == 0
    out = capsys.readouterr().out
    names = [
        f"{env}/{label}/seed_{s}"
        for s in range(3)
        for env in ("Pendulum-v1", "InvertedPendulum-v5")
        for label in ("sac", "maxlogp")
    ]
    for name in names:
        status = json.loads((repo / "study/runs" / name / "status.json").read_text())
        assert status["state"] == "done" and status["step"] == 300, name
        assert not (repo / "study/runs" / name / "checkpoint").exists()  # records, never checkpoints
        config = json.loads((repo / "study/runs" / name / "config.json").read_text())
        assert config["git_commit"].startswith(code_commit(load_plan(plan), repo)), name
    assert (
        json.loads((repo / "study/runs/Pendulum-v1/maxlogp/seed_0/config.json").read_text())["config"]["select"]
        == "max-logp"
    )
    assert _git(repo, "status", "--porcelain") == ""  # records and log all committed
    assert "records: study, the finished runs so far (12 of 12)" in _git(repo, "log", "-1", "--format=%s")
    log = (repo / "study/log.md").read_text().splitlines()
    assert "`dpsac study run` starts at commit" in log[-2] and "0 of 12 runs done" in log[-2]
    assert "`dpsac study run` stops (the sweep ended): 12 of 12 runs done; no run under way" in log[-1]
    assert "start Pendulum-v1/sac/seed_0" in out
    # again: nothing left to train, and the log says so
    assert main(argv) == 0
    assert "12 of 12 runs done" in (repo / "study/log.md").read_text().splitlines()[-2]
    assert main(["study", "status", str(plan)]) == 0
    assert "12 of 12 runs done and committed; 0 to go" in capsys.readouterr().out
    assert main(["study", "report", str(plan), "--no-figures"]) == 0
    summary = json.loads((repo / "study/report/summary.json").read_text())
    assert summary["study"]["complete"] and set(summary["study"]["tasks"]) == {"Pendulum-v1", "InvertedPendulum-v5"}
    assert {t["verdict"] for t in summary["study"]["tasks"].values()} <= {
        "maxlogp ahead",
        "sac ahead",
        "no difference shown",
    }


def test_the_how_tos_plan_is_valid_and_goes_to_the_sweep_as_two_variants() -> None:
    plan = load_plan(REPO / "docs/compare-your-variant.toml")
    assert plan.runs == 10 and {c.total_steps for c in plan.configs()} == {8_000}
    assert [c.select for c in plan.configs()[:2]] == ["min-logp", "max-logp"]
    args = sweep_args(plan)
    assert args[args.index("--variants") + 1 : args.index("--variants") + 3] == [
        "sac=algo=sac",
        "maxlogp=algo=dpsac,select=max-logp",
    ]


def test_the_backend_options_go_to_the_sweep_and_slurm_waits_for_its_jobs() -> None:
    from dpsac.cli import build_parser
    from dpsac.commands import _backend_args

    def args(*argv: str) -> list[str]:
        return _backend_args(build_parser().parse_args(["study", "run", "plan.toml", *argv]))

    assert args() == []
    assert args("--backend", "ray", "--address", "auto") == ["--backend", "ray", "--address", "auto"]
    assert args(
        "--backend", "slurm", "--slurm-partition", "gpu", "--slurm-time", "1-00", "--slurm-option", "qos=high"
    ) == [
        "--backend",
        "slurm",
        "--slurm-partition",
        "gpu",
        "--slurm-time",
        "1-00",
        "--slurm-option=qos=high",
        "--wait",
    ]


def test_unfinished_runs_of_another_cpu_kind_are_set_aside_and_logged(repo: Path, tmp_path: Path) -> None:
    from dpsac.study.run import Study

    plan = _plan(repo, tmp_path / "root")
    _commit_plan(repo, plan)
    root = tmp_path / "root"
    for name, state in (("Pendulum-v1/sac/seed_0", "running"), ("Pendulum-v1/maxlogp/seed_0", "done")):
        (root / "runs" / name).mkdir(parents=True)
        (root / "runs" / name / "status.json").write_text(json.dumps({"state": state, "step": 100}))
    (root / "cpu_isa").write_text("avx avx2 fma\n")
    said: list[str] = []
    study = Study(load_plan(plan), repo, root, said.append)
    study.set_aside("avx avx2 fma avx512f")
    assert not (root / "runs/Pendulum-v1/sac/seed_0").exists() and (root / "runs/Pendulum-v1/maxlogp/seed_0").exists()
    assert [p.relative_to(root).parts[0] for p in root.glob("set-aside/*/Pendulum-v1/sac/seed_0")] == ["set-aside"]
    assert (root / "cpu_isa").read_text() == "avx avx2 fma avx512f\n"
    assert "Pendulum-v1/sac/seed_0 trained on another CPU kind (avx avx2 fma)" in said[0]
    assert "Pendulum-v1/sac/seed_0 trained on another CPU kind" in (repo / "study/log.md").read_text()
    study.set_aside("avx avx2 fma avx512f")  # the same kind again: nothing moves
    assert (root / "runs/Pendulum-v1/maxlogp/seed_0").exists() and len(said) == 1


@pytest.mark.parametrize("damage", [b"\xff\xfe", b"", b"{'avx': 1}"], ids=["not-utf8", "empty", "not-features"])
def test_a_damaged_cpu_kind_file_is_one_line_and_sets_nothing_aside(repo: Path, tmp_path: Path, damage: bytes) -> None:
    from dpsac.study.run import Study

    plan = _plan(repo, tmp_path / "root")
    _commit_plan(repo, plan)
    root = tmp_path / "root"
    (root / "runs/Pendulum-v1/sac/seed_0").mkdir(parents=True)
    (root / "runs/Pendulum-v1/sac/seed_0/status.json").write_text(json.dumps({"state": "running", "step": 100}))
    (root / "cpu_isa").write_bytes(damage)
    study = Study(load_plan(plan), repo, root, lambda _: None)
    with pytest.raises(ConfigError, match=r"cpu_isa is damaged \(.*\): it names the CPU kind") as e:
        study.set_aside("avx avx2 fma")
    assert "\n" not in str(e.value)
    assert (root / "runs/Pendulum-v1/sac/seed_0").exists() and not (root / "set-aside").exists()
    assert (root / "cpu_isa").read_bytes() == damage
