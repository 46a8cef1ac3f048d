"""The trained agents under trained/ load by path and replay the first episodes of their recorded evaluation."""

from __future__ import annotations

import csv
import json
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from dpsac import load_policy
from dpsac.envs import _make_raw
from dpsac.evaluate import eval_seed, run_episodes
from dpsac.study import StudyPlan, load_plan

from helpers import dpsac_eval

ROOT = Path(__file__).resolve().parent.parent
AGENTS = Path(os.environ.get("DPSAC_AGENTS", ROOT / "trained"))
EPISODES = 5  # the first 5 of the recorded evaluation's 10 episodes, replayed from the same initial states


@dataclass(frozen=True)
class AgentSet:
    """The agents experiments/make_trained.py made of one study's runs, in one folder, with their page."""

    folder: Path  # <folder>/<task>/<label>/
    plan: StudyPlan  # the study's records, tasks, labels and seeds
    page: Path  # written last, once every agent of the set is made
    others: frozenset[str] = frozenset()  # agents of other records in the folder

    @property
    def records(self) -> Path:
        return ROOT / self.plan.records


SETS = (
    # the 100k study's, with TD3 from the parity runs (the one task the project has TD3 runs of)
    AgentSet(AGENTS, load_plan(ROOT / "docs/study/plan.toml"), ROOT / "docs/trained.md", frozenset({"Hopper-v5/td3"})),
    # the 1M study's: its lower-median seeds at 1,000,000 steps
    AgentSet(
        AGENTS / "1m", load_plan(ROOT / "docs/study/walker2d-1m/plan.toml"), ROOT / "docs/study/walker2d-1m/trained.md"
    ),
)


def folders(agents: AgentSet) -> list[Path]:
    return sorted(d for d in agents.folder.glob("*/*") if (d / "agent.json").exists())


FOLDERS = [d for agents in SETS for d in folders(agents)]


def finished_sets(agents: AgentSet) -> dict[str, list[Path]]:
    """The study's finished runs of each "task/label" whose seeds are all done or diverged (the plan)."""
    finished: dict[str, list[Path]] = {}
    ended: dict[str, int] = {}
    for records in (agents.records, agents.records.parent / "diverged"):
        for s in records.glob("*/*/seed_*/status.json"):
            state, key = json.loads(s.read_text())["state"], f"{s.parents[2].name}/{s.parents[1].name}"
            ended[key] = ended.get(key, 0) + (state in ("done", "diverged"))
            if state == "done" and records == agents.records:
                finished.setdefault(key, []).append(s.parent)
    return {key: runs for key, runs in finished.items() if ended[key] == len(agents.plan.seeds)}


def lower_median_seed(runs: list[Path]) -> int:
    """experiments/make_trained.py's rule: the lower median by the final evaluation's mean return, ties to the lower
    seed."""
    ranked = []
    for run in runs:
        with open(run / "eval.csv", newline="") as f:
            last = list(csv.DictReader(f))[-1]
        ranked.append((float(last["return_mean"]), int(run.name.removeprefix("seed_"))))
    return sorted(ranked)[(len(ranked) - 1) // 2][1]


@pytest.mark.parametrize("agents", SETS, ids=[a.folder.relative_to(AGENTS.parent).as_posix() for a in SETS])
def test_each_agent_is_the_median_seed_of_a_finished_set_and_all_are_there_once_their_page_is(
    agents: AgentSet,
) -> None:
    # SAC's and DP-SAC's of a task once its seeds of that label are finished, as the plan fixes; the finishing
    # script makes them, and a session's end may stop it part-way, so all are required once their page is written
    sets = finished_sets(agents)
    names = [f"{d.parent.name}/{d.name}" for d in folders(agents)]
    assert set(names) <= {*agents.others, *sets}, (names, sorted(sets))
    assert agents.others <= set(names) or not names, (names, agents.others)
    if agents.page.exists():
        prefix = re.escape(agents.folder.relative_to(AGENTS.parent).as_posix())
        listed = re.findall(rf"\| `{prefix}/([^`/]+/[^`/]+)` \|", agents.page.read_text())
        assert listed == names, (listed, names)
        if len(sets) == len(agents.plan.tasks) * len(agents.plan.labels):
            assert names == sorted({*agents.others, *sets})
    for d in folders(agents):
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
            records = agents.records.relative_to(ROOT).as_posix()
            assert agent["records"] == f"{records}/{d.parent.name}/{d.name}/seed_{agent['seed']}"


@pytest.mark.parametrize("folder", FOLDERS, ids=[d.relative_to(AGENTS).as_posix().replace("/", "-") for d in FOLDERS])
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
