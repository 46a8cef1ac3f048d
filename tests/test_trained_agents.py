"""The trained agents under agents/ load by path and replay the first episodes of their recorded evaluation."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest

from dpsac import load_policy
from dpsac.envs import _make_raw
from dpsac.evaluate import eval_seed, run_episodes

from helpers import dpsac_eval

AGENTS = Path(os.environ.get("DPSAC_AGENTS", Path(__file__).resolve().parent.parent / "agents"))
TASKS = ("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5")
LABELS = ("dpsac", "sac")
EPISODES = 5  # the first 5 of the recorded evaluation's 10 episodes, replayed from the same initial states
FOLDERS = sorted(d for d in AGENTS.glob("*/*") if (d / "agent.json").exists())
STUDY = Path(__file__).resolve().parent.parent / "docs" / "study" / "runs"


def test_the_agents_are_those_of_every_finished_set_of_seeds() -> None:
    # TD3 from the parity runs (the one task the project has TD3 runs of); SAC's and DP-SAC's once the study's 80
    # runs are all finished, as its plan's addendum fixes
    # the runs the trainer stopped as diverged are results too, kept apart (benchmarks/study.sh), and no agent
    states = [json.loads(s.read_text())["state"] for s in STUDY.glob("*/*/seed_*/status.json")]
    diverged = [json.loads(s.read_text())["state"] for s in (STUDY.parent / "diverged").glob("*/*/seed_*/status.json")]
    study_done = states.count("done") + diverged.count("diverged") == 80
    expected = ["Hopper-v5/td3", *(f"{t}/{a}" for t in TASKS for a in LABELS if study_done)]
    assert [f"{d.parent.name}/{d.name}" for d in FOLDERS] == sorted(expected)
    for d in FOLDERS:
        assert sorted(p.name for p in d.iterdir()) == [
            "agent.json",
            "config.json",
            "policy.json",
            "policy.safetensors",
        ]
        assert (d / "policy.safetensors").stat().st_size < 1_500_000  # about a megabyte at most: 2 policies 256x256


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
    # about the episodes' spread, so the mean of the replays is held to the recorded episodes' within 1.5 S.D.
    recorded = agent["returns"][:EPISODES]
    spread = 1.5 * agent["return_std"] + 1e-3 * abs(agent["return_mean"])
    assert abs(np.mean(returns) - np.mean(recorded)) <= spread, (returns, recorded, spread)


def test_dpsac_eval_runs_an_agent_by_its_path() -> None:
    folder = AGENTS / "Hopper-v5" / "td3"
    result = dpsac_eval(folder, 1)
    agent = json.loads((folder / "agent.json").read_text())
    # the first episode of the recorded evaluation, from the same initial state, within the episode noise
    spread = 1.5 * agent["return_std"] + 1e-3 * abs(agent["return_mean"])
    assert result["env"] == "Hopper-v5" and abs(result["returns"][0] - agent["returns"][0]) <= spread, result
