"""The trained agents under trained/ load by path and replay the first episodes of their recorded evaluation."""

from __future__ import annotations

import csv
import json
import os
import re
from pathlib import Path

import numpy as np
import pytest

from dpsac import load_policy
from dpsac.envs import _make_raw
from dpsac.evaluate import eval_seed, run_episodes

from helpers import dpsac_eval

AGENTS = Path(os.environ.get("DPSAC_AGENTS", Path(__file__).resolve().parent.parent / "trained"))
TASKS = ("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
LABELS = ("dpsac", "sac")
SEEDS = 10  # per task and label in the study (docs/study/plan.md)
EPISODES = 5  # the first 5 of the recorded evaluation's 10 episodes, replayed from the same initial states
FOLDERS = sorted(d for d in AGENTS.glob("*/*") if (d / "agent.json").exists())
STUDY = Path(__file__).resolve().parent.parent / "docs" / "study" / "runs"
PAGE = Path(__file__).resolve().parent.parent / "docs" / "trained.md"  # experiments/make_trained.py writes it last


def finished_sets() -> dict[str, list[Path]]:
    """The study's finished runs of each "task/label" whose 10 seeds are all done or diverged (the plan)."""
    finished: dict[str, list[Path]] = {}
    ended: dict[str, int] = {}
    for records in (STUDY, STUDY.parent / "diverged"):
        for s in records.glob("*/*/seed_*/status.json"):
            state, key = json.loads(s.read_text())["state"], f"{s.parents[2].name}/{s.parents[1].name}"
            ended[key] = ended.get(key, 0) + (state in ("done", "diverged"))
            if state == "done" and records == STUDY:
                finished.setdefault(key, []).append(s.parent)
    return {key: runs for key, runs in finished.items() if ended[key] == SEEDS}


def lower_median_seed(runs: list[Path]) -> int:
    """experiments/make_trained.py's rule: the lower median by the final evaluation's mean return, ties to the lower
    seed."""
    ranked = []
    for run in runs:
        with open(run / "eval.csv", newline="") as f:
            last = list(csv.DictReader(f))[-1]
        ranked.append((float(last["return_mean"]), int(run.name.removeprefix("seed_"))))
    return sorted(ranked)[(len(ranked) - 1) // 2][1]


def test_each_agent_is_the_median_seed_of_a_finished_set_and_all_are_there_once_their_page_is() -> None:
    # TD3 from the parity runs (the one task the project has TD3 runs of); SAC's and DP-SAC's of a task once its 10
    # seeds of that label are finished, as the plan's addendum fixes; experiments/study_finish.sh makes them, and a
    # session's end may stop it part-way, so all of them are required once the call that ends writes their page
    sets = finished_sets()
    names = [f"{d.parent.name}/{d.name}" for d in FOLDERS]
    assert "Hopper-v5/td3" in names and set(names) <= {"Hopper-v5/td3", *sets}, (names, sorted(sets))
    if PAGE.exists():
        listed = re.findall(r"\| `trained/([^`]+)` \|", PAGE.read_text())
        assert listed == names, (listed, names)
        if len(sets) == len(TASKS) * len(LABELS):
            assert names == sorted({"Hopper-v5/td3", *sets})
    for d in FOLDERS:
        assert sorted(p.name for p in d.iterdir()) == [
            "agent.json",
            "config.json",
            "policy.json",
            "policy.safetensors",
        ]
        assert (d / "policy.safetensors").stat().st_size < 1_500_000  # about a megabyte at most: 2 policies 256x256
        agent = json.loads((d / "agent.json").read_text())
        runs = sets.get(f"{d.parent.name}/{d.name}")
        if runs is not None:
            assert agent["seed"] == lower_median_seed(runs) and agent["picked_from"] == len(runs), agent["seed"]
            assert agent["records"] == f"docs/study/runs/{d.parent.name}/{d.name}/seed_{agent['seed']}"


@pytest.mark.parametrize("folder", FOLDERS, ids=[f"{d.parent.name}-{d.name}" for d in FOLDERS])
def test_an_agent_replays_its_recorded_evaluation(folder: Path) -> None:
    agent = json.loads((folder / "agent.json").read_text())
    config = json.loads((folder / "config.json").read_text())["config"]
    assert (agent["task"], agent["label"], agent["seed"]) == (folder.parent.name, folder.name, config["seed"])
    assert agent["steps"] == config["total_steps"] and len(agent["returns"]) == config["eval_episodes"]
    assert agent["return_mean"] == pytest.approx(np.mean(agent["returns"]))
    policy = load_policy(folder)
    assert policy.meta["env"] == agent["task"] and policy.meta["algo"] == agent["algo"]
    returns, _ = run_episodes(policy, _make_raw(agent["task"]), EPISODES, eval_seed(agent["seed"]))
    # the same initial states as the run's last evaluation, but the numpy policy's float32 sums run in another
    # order than XLA's, and over hundreds of steps a fall comes earlier or later: an episode's return can move by
    # about the episodes' spread S (Walker2d-v5 SAC: 577 recorded, 1577 replayed), as if drawn afresh. Two means of
    # 5 such draws differ with S.D. S * sqrt(2 / 5), so 2.5 S is 4 of those: a chance failure of one of the nine
    # agents is then rare, and a policy of another task or an untrained one still falls far outside
    recorded = agent["returns"][:EPISODES]
    spread = 2.5 * agent["return_std"] + 1e-3 * abs(agent["return_mean"])
    assert abs(np.mean(returns) - np.mean(recorded)) <= spread, (returns, recorded, spread)


def test_dpsac_eval_runs_an_agent_by_its_path() -> None:
    folder = AGENTS / "Hopper-v5" / "td3"
    result = dpsac_eval(folder, 1)
    agent = json.loads((folder / "agent.json").read_text())
    # the first episode of the recorded evaluation, from the same initial state, within the episode noise
    spread = 1.5 * agent["return_std"] + 1e-3 * abs(agent["return_mean"])
    assert result["env"] == "Hopper-v5" and abs(result["returns"][0] - agent["returns"][0]) <= spread, result
