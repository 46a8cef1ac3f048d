"""experiments/make_trained.py on records written by hand: which seed becomes a task's trained agent, and what it
copies."""

from __future__ import annotations

import contextlib
import importlib.util
import io
import json
import os
import queue
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from dpsac.report.history import stops

from helpers import write_run

SCRIPT = Path(__file__).resolve().parents[1] / "experiments" / "make_trained.py"
_spec = importlib.util.spec_from_file_location("make_trained", SCRIPT)
assert _spec is not None and _spec.loader is not None
make_trained = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(make_trained)


def _argv(records: Path | str, policies: Path, out: Path, page: Path, *extra: str) -> list[str]:
    return [str(records), *extra, "--policies", str(policies), "--out", str(out), "--page", str(page)]


def agents(records: Path | str, policies: Path, out: Path, page: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    """The script's main() in this process, as its command line would run it (a subprocess costs a second)."""
    argv = _argv(records, policies, out, page, *extra)
    stdout, stderr, code = io.StringIO(), io.StringIO(), 0
    with contextlib.redirect_stdout(stdout), contextlib.redirect_stderr(stderr):
        saved, sys.argv = sys.argv, [str(SCRIPT), *argv]
        try:
            make_trained.main()
        except SystemExit as e:
            if isinstance(e.code, str):  # what the interpreter prints to stderr, with status 1
                print(e.code, file=sys.stderr)
                code = 1
            else:
                code = int(e.code or 0)
        finally:
            sys.argv = saved
    return subprocess.CompletedProcess(argv, code, stdout.getvalue(), stderr.getvalue())


def agents_cli(records: Path, policies: Path, out: Path, page: Path, *extra: str) -> subprocess.CompletedProcess[str]:
    """The script as a command (its retraining workers import it as the main module: it must be one)."""
    argv = [sys.executable, str(SCRIPT), *_argv(records, policies, out, page, *extra)]
    return subprocess.run(argv, capture_output=True, text=True, timeout=300)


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
    assert done.stdout.splitlines() == [
        "Hopper-v5 dpsac: seed 2, the median of 3, 7.0",
        "Hopper-v5 sac: seed 0, the median of 10, 4.0",
    ]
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
    shown = records / "Hopper-v5" / "sac" / "seed_0"
    assert f"| Hopper-v5 | SAC | 4 ± 0 | 0 | 10 | 100,000 | `{out}/Hopper-v5/sac` | `{shown}` |" in text
    assert "Each is the policy its run ended with." in text and agent["retrained"] is False


def test_a_second_set_of_agents_below_out_is_its_own_and_a_call_on_out_leaves_it(tmp_path: Path) -> None:
    """The 1M study's agents go to trained/1m/<task>/<label> with a page of their own (--about says which they
    are); a later call for the agents in trained/ removes its own stale agents, never that set."""
    records, policies, out = tmp_path / "records", tmp_path / "policies", tmp_path / "trained"
    for seed, score in enumerate([3.0, 1.0, 2.0]):
        d = write_run(records, "Walker2d-v5", "dpsac", seed, [(1_000_000, score)], total=1_000_000)
        (policies / d.relative_to(records)).mkdir(parents=True)
        for name in ("policy.json", "policy.safetensors"):
            (policies / d.relative_to(records) / name).write_text(f"dpsac {seed}")
    about = "on Walker2d-v5, DP-SAC after 1,000,000 steps of [the study](README.md)"
    done = agents(records, policies, out / "1m", tmp_path / "1m.md", "--about", about)
    assert done.returncode == 0, done.stderr
    assert done.stdout.splitlines() == ["Walker2d-v5 dpsac: seed 2, the median of 3, 2.0"]
    text = (tmp_path / "1m.md").read_text()
    assert f"Trained policies to try without training first: {about}; each is the seed" in text
    assert f"dpsac eval {out / '1m'}/Walker2d-v5/dpsac --episodes 10" in text  # its own task, not Hopper-v5
    first = write_run(tmp_path / "short", "Hopper-v5", "sac", 0, [(100_000, 5.0)], total=100_000)
    (policies / "Hopper-v5" / "sac" / "seed_0").mkdir(parents=True)
    for name in ("policy.json", "policy.safetensors"):
        (policies / "Hopper-v5" / "sac" / "seed_0" / name).write_text("sac 0")
    assert first.exists()
    done = agents(tmp_path / "short", policies, out, tmp_path / "a.md")
    assert done.returncode == 0, done.stderr
    assert (out / "Hopper-v5" / "sac" / "agent.json").exists()
    assert (out / "1m" / "Walker2d-v5" / "dpsac" / "policy.json").read_text() == "dpsac 2"
    text = (tmp_path / "a.md").read_text()
    assert f"dpsac eval {out}/Hopper-v5/sac --episodes 10" in text and about not in text  # an agent it has


def test_a_folder_with_a_label_gives_that_label_alone_and_a_label_in_two_folders_is_refused(
    tmp_path: Path,
) -> None:
    study, parity, policies = tmp_path / "study", tmp_path / "parity", tmp_path / "policies"
    runs = [(study, "sac", 0, 1.0), (parity, "td3", 5, 3.0), (parity, "td3", 6, 2.0), (parity, "sac", 7, 9.0)]
    for root, label, seed, score in runs:
        d = write_run(root, "Hopper-v5", label, seed, [(100_000, score)], total=100_000)
        (policies / d.relative_to(root)).mkdir(parents=True)
        for name in ("policy.json", "policy.safetensors"):
            (policies / d.relative_to(root) / name).write_text(f"{label} {seed}")
    out = tmp_path / "agents"
    done = agents(study, policies, out, tmp_path / "a.md", f"{parity}:td3")
    assert done.returncode == 0, done.stderr
    # parity's SAC seed is not taken beside the study's: only the label named comes from there
    assert done.stdout.splitlines() == [
        "Hopper-v5 sac: seed 0, the median of 1, 1.0",
        "Hopper-v5 td3: seed 6, the median of 2, 2.0",
    ]
    assert (out / "Hopper-v5" / "td3" / "policy.json").read_text() == "td3 6"
    # its policy gone from the policies' folder (its machine gone), the agent made before from it is kept as it is
    shutil.rmtree(policies / "Hopper-v5" / "td3")
    again = agents(study, policies, out, tmp_path / "a.md", f"{parity}:td3")
    assert again.returncode == 0, again.stderr
    assert (out / "Hopper-v5" / "td3" / "policy.json").read_text() == "td3 6"
    # one made before from a retraining that parts from its record keeps its own score, and the page says so
    made = json.loads((out / "Hopper-v5" / "td3" / "agent.json").read_text())
    own = {"steps": 100_000, "return_mean": 2.5, "return_std": 0.5, "returns": [2.0, 3.0]}
    unmatched = {**made, **own, "retrained": True, "differs": "its eval.csv differs at step 5000 (return_mean)"}
    (out / "Hopper-v5" / "td3" / "agent.json").write_text(json.dumps(unmatched))
    again = agents(study, policies, out, tmp_path / "a.md", f"{parity}:td3")
    assert again.returncode == 0, again.stderr
    assert json.loads((out / "Hopper-v5" / "td3" / "agent.json").read_text()) == unmatched
    text = (tmp_path / "a.md").read_text()
    assert "Hopper-v5 TD3 (seed 6) is the same seed trained again" in text
    assert "(its eval.csv differs at step 5000 (return_mean)): its score is its own last evaluation, 2, not" in text
    # but not once it no longer matches its run's record
    (out / "Hopper-v5" / "td3" / "config.json").write_text("{}")
    gone = agents(study, policies, out, tmp_path / "a.md", f"{parity}:td3")
    assert gone.returncode != 0 and "seed_6' lacks policy.json, policy.safetensors" in gone.stderr, gone.stderr
    refused = agents(study, policies, out, tmp_path / "b.md", f"{parity}:sac")
    assert refused.returncode != 0 and not (tmp_path / "b.md").exists()
    both = f"Hopper-v5 sac is in both {str(study)!r} and {str(parity)!r}: name one"
    assert refused.stderr.strip() == f"make_trained: {both}"
    bad = agents(study, policies, out, tmp_path / "b.md", f"{parity}:")
    assert bad.returncode == 2 and f"'{parity}:' is neither FOLDER nor FOLDER:LABEL" in bad.stderr
    workers = agents(study, policies, out, tmp_path / "b.md", "--workers", "0")
    assert workers.returncode == 2 and "--workers=0 is invalid: must be at least 1" in workers.stderr


def test_a_run_without_its_policy_is_one_line_naming_it(tmp_path: Path) -> None:
    records, policies = tmp_path / "records", tmp_path / "policies"
    write_run(records, "Hopper-v5", "sac", 0, [(100_000, 1.0)], total=100_000)
    done = agents(records, policies, tmp_path / "agents", tmp_path / "a.md")
    assert done.returncode != 0 and not (tmp_path / "a.md").exists()
    assert done.stderr.strip().splitlines() == [
        f"make_trained: policies={str(policies)!r} is invalid: {str(policies / 'Hopper-v5' / 'sac' / 'seed_0')!r} "
        "lacks policy.json, policy.safetensors (--retrain DIR trains it again)"
    ]


def test_a_gif_of_a_task_without_a_dpsac_agent_is_one_line_naming_the_tasks_that_have_one(tmp_path: Path) -> None:
    records = tmp_path / "records"
    write_run(records, "Hopper-v5", "dpsac", 0, [(100_000, 1.0)], total=100_000)
    argv = (records, tmp_path / "policies", tmp_path / "agents", tmp_path / "a.md", "--videos", str(tmp_path / "v"))
    done = agents(*argv, "--gif", "Hoper-v5")
    assert done.returncode != 0 and not (tmp_path / "a.md").exists()
    assert done.stderr.strip() == "make_trained: --gif Hoper-v5 is invalid: the tasks with a DP-SAC agent are Hopper-v5"


def _sweep(out: Path) -> list[str]:
    sets = ["exploration_steps=200", "hidden=32,32", "batch_size=64", "eval_every=300", "eval_episodes=1"]
    sets += ["checkpoint_every=300", "log_every=100", "device=cpu", "total_steps=1200"]
    flags = ["--algos", "sac", "--envs", "Hopper-v5", "--seeds", "0", "--out", str(out)]
    return [sys.executable, "-m", "dpsac.cli", "sweep", *flags, *(a for x in sets for a in ("--set", x))]


@pytest.mark.slow  # three real trainings: in CI's slow step
def test_a_run_without_its_policy_is_trained_again_through_its_stops_into_the_same_policy(tmp_path: Path) -> None:
    out, records, policies, retrained = (tmp_path / n for n in ("runs", "records", "policies", "retrained"))
    run = out / "Hopper-v5" / "sac" / "seed_0"
    # a sweep stopped by SIGTERM part-way, between two checkpoints, then run again to its end
    proc = subprocess.Popen(_sweep(out), start_new_session=True, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 240
    while not (run / "progress.csv").exists() or len((run / "progress.csv").read_text().splitlines()) < 6:
        assert proc.poll() is None and time.monotonic() < deadline, "the sweep ended before it could be stopped"
        time.sleep(0.02)
    os.killpg(proc.pid, signal.SIGTERM)
    assert proc.wait(timeout=120) != 0
    assert proc.stderr is not None
    proc.stderr.close()
    again = subprocess.run(_sweep(out), capture_output=True, text=True, timeout=300)
    assert again.returncode == 0, again.stdout + again.stderr
    points = stops(out, "Hopper-v5/sac/seed_0", 300)
    assert len(points) == 1 and points[0] > 400, points
    # the records a study commits: no policy; the policy lost with the machine
    kept = records / "Hopper-v5" / "sac" / "seed_0"
    kept.mkdir(parents=True)
    for name in ("config.json", "status.json", "eval.csv", "progress.csv"):
        shutil.copy(run / name, kept / name)
    (records / "_sweep").mkdir()
    shutil.copy(out / "_sweep" / "events.jsonl", records / "_sweep" / "events.jsonl")
    # beside it a second record whose retraining, queued after the first (one worker), fails at once: stopped
    # part-way, the call has made the first agent already, and before any retraining the one whose policy is there
    broken = records / "Hopper-v5" / "zz" / "seed_0"
    shutil.copytree(kept, broken)
    present = records / "Hopper-v5" / "yy" / "seed_0"
    shutil.copytree(kept, present)
    (policies / "Hopper-v5" / "yy" / "seed_0").mkdir(parents=True)
    for name in ("policy.safetensors", "policy.json"):
        shutil.copy(run / name, policies / "Hopper-v5" / "yy" / "seed_0" / name)
    saved = json.loads((broken / "config.json").read_text())
    saved["config"]["tau"] = 5.0
    (broken / "config.json").write_text(json.dumps(saved))
    agents = tmp_path / "agents"
    part = agents_cli(records, policies, agents, tmp_path / "a.md", "--retrain", str(retrained), "--workers", "1")
    assert part.returncode != 0 and "tau=5.0 is invalid" in part.stderr, part.stderr
    said = f"retraining Hopper-v5/sac/seed_0 into {retrained}: its policy is not under {policies}"
    assert part.stdout.splitlines()[0] == said and f"made {agents / 'Hopper-v5' / 'sac'}" in part.stdout
    assert part.stdout.splitlines()[1] == f"made {agents / 'Hopper-v5' / 'yy'}", part.stdout
    made = agents / "Hopper-v5" / "yy" / "policy.safetensors"
    assert made.read_bytes() == (run / "policy.safetensors").read_bytes()
    for name in ("policy.safetensors", "policy.json"):
        assert (agents / "Hopper-v5" / "sac" / name).read_bytes() == (run / name).read_bytes(), name
    assert json.loads((agents / "Hopper-v5" / "sac" / "agent.json").read_text())["retrained"] is True
    # a later call with the agents kept (committed) and nothing retrained left (a new machine) goes on from them
    shutil.rmtree(broken.parent)
    shutil.rmtree(present.parent)
    done = agents_cli(records, policies, agents, tmp_path / "a.md", "--retrain", str(tmp_path / "elsewhere"))
    assert done.returncode == 0, done.stderr
    assert "retraining" not in done.stdout and not (tmp_path / "elsewhere").exists(), done.stdout
    assert json.loads((agents / "Hopper-v5" / "sac" / "agent.json").read_text())["retrained"] is True
    assert "1 of the 1 runs' policies were no longer on disk" in (tmp_path / "a.md").read_text()
    # a record that is not what the retraining gives: the agent is refused, with the step where they part
    rows = (kept / "eval.csv").read_text().splitlines()
    step = rows[2].split(",")[0]
    rows[2] = ",".join([step, "12345.0", *rows[2].split(",")[2:]])
    (kept / "eval.csv").write_text("\n".join(rows) + "\n")
    refused = agents_cli(records, policies, tmp_path / "agents2", tmp_path / "b.md", "--retrain", str(retrained))
    assert refused.returncode != 0 and not (tmp_path / "b.md").exists()
    assert f"its eval.csv differs at step {step} (return_mean)" in refused.stderr, refused.stderr
    # or, asked to, kept as the seed trained again: scored by its own last evaluation, where it parts named
    kept_anyway = agents_cli(
        records, policies, tmp_path / "agents3", tmp_path / "c.md", "--retrain", str(retrained), "--keep-unmatched"
    )
    assert kept_anyway.returncode == 0, kept_anyway.stderr
    agent = json.loads((tmp_path / "agents3" / "Hopper-v5" / "sac" / "agent.json").read_text())
    last = (retrained / "Hopper-v5" / "sac" / "seed_0" / "eval.csv").read_text().splitlines()[-1].split(",")
    assert agent["differs"] == f"its eval.csv differs at step {step} (return_mean)"
    assert (agent["steps"], agent["return_mean"]) == (int(last[0]), float(last[1])), (agent, last)
    said = f"its score is its own last evaluation, {float(last[1]):.0f}, not the run's"
    assert said in (tmp_path / "c.md").read_text()


def test_each_retraining_takes_a_free_core_of_its_own_and_gives_it_back(monkeypatch: pytest.MonkeyPatch) -> None:
    # dpsac pins a run with threads=1 to the first usable core: two workers left to it would share one core
    usable = sorted(os.sched_getaffinity(0))
    cores = make_trained.worker_cores(len(usable) + 1)
    assert cores == [*usable, usable[0]]  # each core in turn, then round again
    given: queue.Queue[int] = queue.Queue()
    given.put(usable[-1])
    saved = os.sched_getaffinity(0)
    monkeypatch.setattr(make_trained, "free_cores", None)  # the worker's global, as it was after the test
    try:
        make_trained.keep_free_cores(given)
        with make_trained.on_a_free_core():
            assert os.sched_getaffinity(0) == {usable[-1]} and given.empty()  # taken while it runs
        assert given.get_nowait() == usable[-1]  # and given back for the next retraining's fresh worker
    finally:
        os.sched_setaffinity(0, saved)


def test_the_page_plays_each_tasks_dpsac_agent_from_where_it_is_written(tmp_path: Path) -> None:
    agent = {"task": "Hopper-v5", "seed": 3, "picked_from": 10, "steps": 100_000, "records": "r"}
    agent |= {"return_mean": 730.6, "return_std": 167.2, "returns": [680.2]}
    found = [{**agent, "label": "sac"}, {**agent, "label": "dpsac"}]
    text = make_trained.page(found, Path("trained"), Path("docs/trained.md"), Path("docs/img/agents"))
    assert text.count("<video ") == 1  # DP-SAC's alone
    assert '<video src="img/agents/Hopper-v5.webm" title="Hopper-v5"' in text  # relative to docs/
    assert "<video " not in make_trained.page(found, Path("trained"), Path("docs/trained.md"), None)


def test_each_video_is_a_short_clip_and_a_gif_only_where_asked(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    import imageio.v2 as iio

    monkeypatch.setenv("MUJOCO_GL", "")  # dpsac.video chooses, as for a user who set nothing
    monkeypatch.setattr(make_trained, "CLIP_SECONDS", 0.1)  # 12 of Hopper-v5's 125 frames a second, not 10 s
    td3 = Path(__file__).resolve().parents[1] / "trained" / "Hopper-v5" / "td3"
    shutil.copytree(td3, tmp_path / "agents" / "Hopper-v5" / "dpsac")
    shown = [{**json.loads((td3 / "agent.json").read_text()), "label": "dpsac"}]
    make_trained.videos(shown, tmp_path / "agents", tmp_path / "v", [])
    assert [p.name for p in (tmp_path / "v").iterdir()] == ["Hopper-v5.webm"]
    assert len(iio.mimread(tmp_path / "v" / "Hopper-v5.webm", format="FFMPEG", memtest=False)) == 13  # reset + 12
    make_trained.videos(shown, tmp_path / "agents", tmp_path / "v", ["Hopper-v5"])
    assert sorted(p.name for p in (tmp_path / "v").iterdir()) == ["Hopper-v5.gif", "Hopper-v5.webm"]
