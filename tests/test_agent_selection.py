"""experiments/agents.py on records written by hand: which seed becomes a task's trained agent, and what it copies."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

from helpers import write_run

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "agents.py"


def agents(records: Path, policies: Path, out: Path, page: Path) -> subprocess.CompletedProcess[str]:
    argv = [sys.executable, str(SCRIPT), str(records), "--policies", str(policies), "--out", str(out), "--page"]
    return subprocess.run([*argv, str(page)], capture_output=True, text=True, timeout=120)


def test_the_lower_median_seed_is_copied_with_its_config_and_score(tmp_path: Path) -> None:
    records, policies, out, page = tmp_path / "records", tmp_path / "policies", tmp_path / "agents", tmp_path / "a.md"
    # 10 SAC seeds whose final scores rank 5th and 6th in a tie (seeds 0 and 9 at 4.0): the lower seed is taken;
    # an earlier evaluation that would rank otherwise counts for nothing
    finals = [4.0, 3.0, 9.0, 1.0, 7.0, 3.0, 8.0, 2.0, 6.0, 4.0]
    runs = {("sac", seed): score for seed, score in enumerate(finals)} | {
        ("dpsac", s): v for s, v in enumerate([5, 9, 7])
    }
    for (label, seed), score in runs.items():
        d = write_run(
            records, "Hopper-v5", label, seed, [(50_000, 100.0 - seed), (100_000, float(score))], total=100_000
        )
        p = policies / d.relative_to(records)
        p.mkdir(parents=True)
        (p / "policy.json").write_text(json.dumps({"seed": seed}))
        (p / "policy.safetensors").write_bytes(bytes([seed]) * 8)
    (out / "Hopper-v5" / "td3").mkdir(parents=True)  # an agent from an earlier pick, of a label no longer there
    (out / "Hopper-v5" / "td3" / "agent.json").write_text("{}")
    done = agents(records, policies, out, page)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["Hopper-v5 dpsac: seed 2 of 3, 7.0", "Hopper-v5 sac: seed 0 of 10, 4.0"]
    sac = out / "Hopper-v5" / "sac"
    assert sorted(p.name for p in sac.iterdir()) == ["agent.json", "config.json", "policy.json", "policy.safetensors"]
    assert json.loads((sac / "policy.json").read_text()) == {"seed": 0}
    assert (sac / "policy.safetensors").read_bytes() == bytes([0]) * 8
    assert (sac / "config.json").read_bytes() == (records / "Hopper-v5" / "sac" / "seed_0" / "config.json").read_bytes()
    agent = json.loads((sac / "agent.json").read_text())
    assert (agent["seed"], agent["steps"], agent["return_mean"], agent["returns"]) == (0, 100_000, 4.0, [4.0, 4.0])
    assert agent["picked_from"] == 10 and agent["records"] == str(records / "Hopper-v5" / "sac" / "seed_0")
    assert not (out / "Hopper-v5" / "td3").exists()  # the stale agent is gone
    text = page.read_text()
    assert f"| Hopper-v5 | SAC | 4 ± 0 | 0 of 10 | 100,000 | `{out}/Hopper-v5/sac` |" in text


def test_a_run_without_its_policy_is_one_line_naming_it(tmp_path: Path) -> None:
    records, policies = tmp_path / "records", tmp_path / "policies"
    write_run(records, "Hopper-v5", "sac", 0, [(100_000, 1.0)], total=100_000)
    done = agents(records, policies, tmp_path / "agents", tmp_path / "a.md")
    assert done.returncode != 0 and not (tmp_path / "a.md").exists()
    assert done.stderr.strip().splitlines() == [
        f"agents: policies={str(policies)!r} is invalid: {str(policies / 'Hopper-v5' / 'sac' / 'seed_0')!r} lacks "
        "policy.json, policy.safetensors"
    ]
