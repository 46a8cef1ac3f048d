"""The project's trained agents: the median seed's final policy of each task and label of a study.

    python experiments/make_trained.py [docs/study/runs docs/parity/runs:td3] --policies ~/study/runs [--out trained]
        [--page docs/trained.md] [--about TEXT] [--videos docs/img/agents [--gif TASK...]]
        [--retrain DIR [--workers 2] [--keep-unmatched]]

For each task and label of the records folders (each with all its labels, or FOLDER:LABEL for that one), the
seeds are ranked by their evaluation at the budget (the mean return of the final policy's evaluation episodes,
eval.csv's last row: the policy that is kept is that one) and the lower median is taken (rank 5 of 10; ties go
to the lower seed). Its policy.json and policy.safetensors, from the run directory under POLICIES (the records
in the repository hold no policies), are copied into OUT/<task>/<label>/ with the run's config.json (so that
``dpsac eval OUT/<task>/<label>`` plays the initial states of the run's own evaluation episodes) and agent.json
(the score, the seed, where the run's records are). The page lists them. An agent already in OUT from the same run
is kept.

A run's policy lives only on the machine that trained it. With --retrain DIR, a chosen run whose policy is not
under POLICIES is trained again into DIR from its config.json, stopped and resumed where the study's run was (the
sweep's events say where: a resume starts the episode in progress afresh, so it is part of the run's history),
and kept only if every row of its eval.csv and progress.csv equals the record's but for the clocks: the agent is
then the very policy the study scored. An unfinished retraining starts again from 0, since a stop of its own
would add a resume the record does not have; a finished one in DIR is checked again and reused. A retraining
that parts from its record (another kind of CPU rounds otherwise) is refused, or with --keep-unmatched kept as the
same seed's policy trained again, with its own last evaluation as its score and the step where it parts named.
Each agent trained again is made in OUT as soon as its retraining ends, and each whose policy is at hand before
any retraining starts: stopped part-way, the call keeps those made, and a later one (on another machine too,
once OUT is committed) goes on from them.

With --videos, each task's DP-SAC agent plays from the first initial state of its recorded evaluation, for its
first 10 seconds (CLIP_SECONDS), into VIDEOS/<task>.webm, which the page plays, and with --gif TASK into
VIDEOS/<task>.gif, smaller, for pages that play no video (the README).
"""

from __future__ import annotations

import argparse
import concurrent.futures
import contextlib
import csv
import dataclasses
import json
import multiprocessing
import multiprocessing.queues
import os
import queue
import shutil
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, NamedTuple

from dpsac.config import Config, ConfigError
from dpsac.device import pin_to_cores
from dpsac.report import shown_path
from dpsac.report.history import stops
from dpsac.report.load import RunData, load_runs
from dpsac.report.same import first_difference
from dpsac.runs import atomic_write_bytes
from dpsac.sweep.local import core_slots

POLICY_FILES = ("policy.json", "policy.safetensors")  # from the run directory; config.json from the records
CLIP_SECONDS = 10  # of each video: a whole Ant-v5 or HalfCheetah-v5 episode is 50 s, megabytes as a GIF
LABELS = {"sac": "SAC", "dpsac": "DP-SAC", "td3": "TD3"}
ABOUT = (  # the page's default: the 100k study's agents
    "for each of the four tasks, SAC and DP-SAC after 100,000 steps of [the study of DP-SAC against SAC]"
    "(study/README.md), and TD3 where the project has runs of it"
)
RULE = (
    "the lower median of the seeds by their evaluation at the budget (of n seeds, the (n + 1) // 2-th from the "
    "lowest: the 5th of 10; ties go to the lower seed)"
)


class Chosen(NamedTuple):
    run: RunData
    records: Path  # the records folder it is in: its path there is its path under the policies' folders
    n_seeds: int  # how many seeds it was picked from


def final_score(run_dir: Path) -> tuple[int, float, float, list[float]]:
    """The final evaluation of the run in ``run_dir``: its step, mean and S.D. of the episode returns, the returns."""
    with open(run_dir / "eval.csv", newline="") as f:
        last = list(csv.DictReader(f))[-1]
    returns = [float(x) for x in last["returns"].split()]
    return int(last["step"]), float(last["return_mean"]), float(last["return_std"]), returns


def median_run(runs: list[RunData]) -> RunData:
    """The lower median of ``runs`` by their final evaluation's mean return, ties to the lower seed."""
    ranked = sorted(runs, key=lambda r: (float(r.returns[-1]), r.seed))
    return ranked[(len(ranked) - 1) // 2]


def pick(folders: Sequence[tuple[Path, str | None]]) -> list[Chosen]:
    """The median run of each task and label, finished runs only, of each records folder every label or the one
    named (a task and label found in two folders is refused)."""
    groups: dict[tuple[str, str], tuple[Path, list[RunData]]] = {}
    for root, only in folders:
        found = [r for r in load_runs(root) if r.finished and only in (None, r.label)]
        if not found:
            what = "no finished run" if only is None else f"no finished run labelled {only!r}"
            raise ConfigError(f"records={str(root)!r} is invalid: it holds {what}")
        for run in found:
            where, runs = groups.setdefault((run.env, run.label), (root, []))
            if where != root:
                raise ConfigError(f"{run.env} {run.label} is in both {str(where)!r} and {str(root)!r}: name one")
            runs.append(run)
    return [Chosen(median_run(runs), root, len(runs)) for _, (root, runs) in sorted(groups.items())]


def check_same(record: Path, retrained: Path) -> None:
    """ConfigError unless the retrained run's records hold every row of the record's (``first_difference``)."""
    differ = first_difference(record, retrained)
    if differ is not None:
        raise ConfigError(
            f"the run retrained in {str(retrained)!r} is not the one recorded in {str(record)!r}: {differ}; the "
            "agent is not kept"
        )


def retrain(run_path: Path, records: Path, policies: Path) -> Path:
    """Trains the recorded run again under ``policies`` on a free core; returns its directory.

    A run whose resumes were exact (config.json's derived.resume) is the run never stopped, so it is trained in
    one go; one recorded before exact resume existed started a fresh episode at each of its stops, so it is
    stopped there too and resumed as it was then, its checkpoint's episode and loop state left out."""
    with on_a_free_core():
        from dpsac import train  # JAX is imported here, in the worker, after the run's thread count is known

        recorded = json.loads((run_path / "config.json").read_text())
        cfg = Config(**{**recorded["config"], "out": str(policies)})
        name = run_path.relative_to(records).as_posix()
        exact = recorded.get("derived", {}).get("resume") == "exact"
        overwrite = True
        for step in [*([] if exact else stops(records, name, cfg.checkpoint_every)), cfg.total_steps]:
            if not overwrite:
                forget_episode(policies / run_path.relative_to(records))
            train(dataclasses.replace(cfg, total_steps=step), resume=not overwrite, overwrite=overwrite, progress=False)
            overwrite = False
    return policies / run_path.relative_to(records)


def forget_episode(run_dir: Path) -> None:
    """The newest checkpoint again, without the episode under way and the loop's carry: its resume starts a fresh
    episode with an empty metric window, as every resume did before checkpoints held them."""
    from dpsac import runs

    arrays, meta = runs.load_checkpoint(run_dir)
    arrays = {k: v for k, v in arrays.items() if not k.startswith(("task.", "window.")) and k != "sampled"}
    runs.save_checkpoint(run_dir, arrays, {k: v for k, v in meta.items() if k not in ("episode_state", "loop")})


free_cores: multiprocessing.queues.Queue[int] | queue.Queue[int] | None = None  # a worker's, from its initializer


def keep_free_cores(cores: multiprocessing.queues.Queue[int] | queue.Queue[int]) -> None:
    """A worker's initializer: the queue of free cores, one for each retraining running."""
    global free_cores
    free_cores = cores


@contextlib.contextmanager
def on_a_free_core() -> Iterator[None]:
    """The block on a core of its own, given back after: a run with ``threads=1`` would take the first usable
    core, the same for every worker (``dpsac.device``), as ``dpsac sweep`` pins each of its runs apart."""
    try:
        core = free_cores.get(timeout=10) if free_cores is not None else None
    except queue.Empty:  # no core to give (a platform without affinity): the run stays where it is
        core = None
    if core is not None:
        pin_to_cores({core})
    try:
        yield
    finally:
        if core is not None and free_cores is not None:
            free_cores.put(core)


def worker_cores(workers: int) -> list[int]:
    """A core for each worker, in turn over the usable ones; none where the platform has no affinity."""
    if not hasattr(os, "sched_setaffinity"):
        return []
    return [core for [core] in core_slots(workers, 1)]  # as `dpsac sweep` gives its runs theirs


def has_policy(directory: Path) -> bool:
    return all((directory / n).exists() for n in POLICY_FILES)


def made_before(chosen: Chosen, out: Path) -> bool:
    """OUT already holds this run's agent: the same records, the same config.json, and its policy files."""
    dest = out / chosen.run.env / chosen.run.label
    try:
        agent = json.loads((dest / "agent.json").read_text())
        same_config = (dest / "config.json").read_bytes() == (chosen.run.path / "config.json").read_bytes()
    except (OSError, ValueError):
        return False
    return agent.get("records") == shown_path(str(chosen.run.path)) and same_config and has_policy(dest)


class Source(NamedTuple):
    """Where a chosen run's policy is: ``path`` (None: nowhere), whether it was trained again, and where a
    retraining parts from the record (None: it does not)."""

    path: Path | None
    retrained: bool = False
    differs: str | None = None


def policy_source(chosen: Chosen, policies: Path, retrained: Path | None, out: Path) -> Source:
    """Under ``policies``; else the agent made before from it in OUT (committed, its machine gone); else under
    ``retrained``; else nowhere."""
    rel = chosen.run.path.relative_to(chosen.records)
    if has_policy(policies / rel):
        return Source(policies / rel)
    if made_before(chosen, out):
        agent = json.loads((out / chosen.run.env / chosen.run.label / "agent.json").read_text())
        return Source(out / chosen.run.env / chosen.run.label, bool(agent.get("retrained")), agent.get("differs"))
    if retrained is not None and has_policy(retrained / rel):
        return Source(retrained / rel, True, first_difference(chosen.run.path, retrained / rel))
    return Source(None)


def retrain_missing(chosen: list[Chosen], policies: Path, into: Path, out: Path, workers: int, keep: bool) -> None:
    """Retrains into ``into``, ``workers`` at a time, each chosen run whose policy is in none of the folders, and
    makes its agent in ``out`` as soon as it is trained, and those whose policy is at hand before any starts, so
    that a stop part-way keeps those made (a later call finds them there); a retraining that parts from its record
    is refused unless ``keep``."""
    missing = []
    for c in chosen:
        rel = c.run.path.relative_to(c.records)
        found = policy_source(c, policies, into, out).path
        if found is None:
            print(f"retraining {rel} into {into}: its policy is not under {policies}", flush=True)
            missing.append(c)
        elif found == into / rel:  # a retraining finished by an earlier call, checked again
            accept(c, policies, into, out, keep)
        elif found == policies / rel:  # at hand: made before any retraining starts, so that a stop keeps it too
            make(c, policies, into, out)
    context = multiprocessing.get_context("spawn")  # a fresh interpreter each: JAX and threads set per run
    cores: multiprocessing.queues.Queue[int] = context.Queue()
    for core in worker_cores(workers):
        cores.put(core)
    # a fresh worker for each retraining (max_tasks_per_child): JAX is set up for each run in a process of its own
    with concurrent.futures.ProcessPoolExecutor(
        workers, mp_context=context, initializer=keep_free_cores, initargs=(cores,), max_tasks_per_child=1
    ) as pool:
        futures = {pool.submit(retrain, c.run.path, c.records, into): c for c in missing}
        for future in concurrent.futures.as_completed(futures):
            print(f"retrained {future.result()}", flush=True)
            accept(futures[future], policies, into, out, keep)


def accept(chosen: Chosen, policies: Path, into: Path, out: Path, keep: bool) -> None:
    """Makes in ``out`` the agent of ``chosen`` retrained in ``into``: if it is the record's run, or ``keep``."""
    source = policy_source(chosen, policies, into, out)
    if source.differs is None:
        print(f"{source.path}: its eval.csv and progress.csv are the record's", flush=True)
    elif keep:
        print(f"{source.path}: kept, though {source.differs} from the record's (--keep-unmatched)", flush=True)
    else:
        check_same(chosen.run.path, into / chosen.run.path.relative_to(chosen.records))  # refused, naming where
    make(chosen, policies, into, out)


def make(chosen: Chosen, policies: Path, into: Path, out: Path) -> None:
    agent = copy_agent(chosen, policies, into, out)
    print(f"made {out / agent['task'] / agent['label']}", flush=True)


def copy_agent(chosen: Chosen, policies: Path, retrained: Path | None, out: Path) -> dict[str, Any]:
    """Copies the run's policy (``policy_source``) into OUT with its config, and writes agent.json: its score is
    the run's last evaluation, or a retraining's own where it parts from the record."""
    run = chosen.run
    dest = out / run.env / run.label
    source = policy_source(chosen, policies, retrained, out)
    if source.path is None:
        expected = policies / run.path.relative_to(chosen.records)
        lacking = ", ".join(n for n in POLICY_FILES if not (expected / n).exists())
        raise ConfigError(
            f"policies={str(policies)!r} is invalid: {str(expected)!r} lacks {lacking} (--retrain DIR trains it again)"
        )
    if source.differs is None:
        score = final_score(run.path)
    elif source.path == dest:  # made before from a retraining that parts from the record: its own score, kept
        agent = json.loads((dest / "agent.json").read_text())
        score = agent["steps"], agent["return_mean"], agent["return_std"], agent["returns"]
    else:
        score = final_score(source.path)
    dest.mkdir(parents=True, exist_ok=True)
    for name in POLICY_FILES if source.path != dest else ():
        atomic_write_bytes(dest / name, (source.path / name).read_bytes())
    atomic_write_bytes(dest / "config.json", (run.path / "config.json").read_bytes())
    step, mean, std, returns = score
    config = json.loads((run.path / "config.json").read_text())
    agent = {
        "task": run.env,
        "label": run.label,
        "algo": config["config"]["algo"],
        "seed": run.seed,
        "steps": step,
        "return_mean": mean,
        "return_std": std,
        "returns": returns,
        "picked_from": chosen.n_seeds,
        "rule": RULE,
        "records": shown_path(str(run.path)),
        "retrained": source.retrained,  # trained again
        "differs": source.differs,  # where the retraining's rows part from the record's; None: they do not
        "git_commit": config.get("git_commit"),
    }
    atomic_write_bytes(dest / "agent.json", (json.dumps(agent, indent=2) + "\n").encode())
    return agent


def videos(agents: list[dict[str, Any]], out: Path, where: Path, gifs: Sequence[str]) -> None:
    """Each task's DP-SAC agent, from its recorded evaluation's first initial state, for at most CLIP_SECONDS:
    a WebM, and a small GIF for each task in ``gifs``."""
    from gymnasium.wrappers import TimeLimit

    from dpsac import load_policy, video
    from dpsac.evaluate import eval_seed, run_episodes

    where.mkdir(parents=True, exist_ok=True)
    for a in agents:
        if a["label"] != "dpsac":
            continue
        policy = load_policy(out / a["task"] / a["label"])
        kinds = [(".webm", (320, 240))] + ([(".gif", (200, 150))] if a["task"] in gifs else [])
        for suffix, size in kinds:
            env = video.render_env(a["task"], size)
            steps = round(CLIP_SECONDS * env.metadata["render_fps"])  # one frame a step
            with video.record(env, where / f"{a['task']}{suffix}") as recorder:
                returns, lengths = run_episodes(policy, TimeLimit(recorder, steps), 1, eval_seed(a["seed"]))
            print(f"{where / a['task']}{suffix}: {lengths[0]} steps, return {returns[0]:.1f}", flush=True)


def page(agents: list[dict[str, Any]], out: Path, where: Path, videos: Path | None, about: str = ABOUT) -> str:
    """The agents' page, written at ``where``; with ``videos``, each task's DP-SAC agent playing (HTML video);
    ``about`` says which agents these are."""
    clips = " ".join(
        f'<video src="{os.path.relpath(videos / (a["task"] + ".webm"), where.parent)}" title="{a["task"]}" '
        'width="240" autoplay loop muted playsinline></video>'
        for a in agents
        if a["label"] == "dpsac" and videos is not None
    )
    lead = (
        f"Each task's DP-SAC agent, up to {CLIP_SECONDS} seconds from the initial state of its recorded "
        "evaluation's first episode:"
    )
    shown = f"\n\n{lead}\n\n{clips}" if clips else ""
    rows = "\n".join(
        f"| {a['task']} | {LABELS.get(a['label'], a['label'])} | {a['return_mean']:.0f} ± {a['return_std']:.0f} "
        f"| {a['seed']} | {a['picked_from']} | {a['steps']:,} | `{out}/{a['task']}/{a['label']}` | `{a['records']}` |"
        for a in agents
    )
    retrained = [a for a in agents if a.get("retrained")]
    same = [a for a in retrained if not a.get("differs")]
    again = (
        f"{len(retrained)} of the {len(agents)} runs' policies were no longer on disk (a run's policy stays on the "
        "machine that trained it); each was trained again from its records' configuration, stopped and resumed "
        "where the run was."
        + (
            f" {len(same)} of them are the very policy the run ended with: every row of their `eval.csv` and "
            "`progress.csv` equals the record's but for the clocks."
            if same
            else ""
        )
        + "".join(
            f" {a['task']} {LABELS.get(a['label'], a['label'])} (seed {a['seed']}) is the same seed trained again on "
            f"another machine, whose arithmetic rounds otherwise ({a['differs']}): its score is its own last "
            f"evaluation, {a['return_mean']:.0f}, not the run's."
            for a in retrained
            if a.get("differs")
        )
        if retrained
        else "Each is the policy its run ended with."
    )
    # the quickstart's task and algorithm where the set has them
    first = min(agents, key=lambda a: (a["label"] != "dpsac", a["task"] != "Hopper-v5", a["task"], a["label"]))
    example = f"{out}/{first['task']}/{first['label']}"
    return f"""# Trained agents

Trained policies to try without training first: {about}; each is the seed whose score is the median of its
seeds. Each folder holds the policy and the run's own configuration; the
score is the run's last evaluation (the mean return ± S.D. of its evaluation episodes). `dpsac eval` plays
the same initial states again, but not the same digits: its numpy policy sums in another order than the
trainer's XLA, and over hundreds of steps a fall comes earlier or later, so its returns can differ from the
recorded ones by about their spread.

| task | algorithm | return | seed | of seeds | steps | folder | the run's records |
|---|---|---|---|---|---|---|---|
{rows}

{again}{shown}

Run one, or record a video of it (needs `dpsac[video]` and, on a machine without a GPU, `libosmesa6`):

```bash
dpsac eval {example} --episodes 10
dpsac eval {example} --episodes 1 --video agent.mp4
```

From Python, with numpy only:

```python
import gymnasium as gym
from dpsac import load_policy

policy = load_policy("{example}")
env = gym.make("{first["task"]}")
obs, _ = env.reset(seed=0)
action = policy(obs)
```

`dpsac export {example} --format onnx` writes it for ONNX Runtime ([Using a trained
agent](using.md)).

Which seed: {RULE}. Each folder's `agent.json` names the run's records in the repository and the commit that
trained it. `tests/test_trained_agents.py` loads every agent and replays the first episodes of its last
evaluation.
"""


def records_folder(text: str) -> tuple[Path, str | None]:
    """FOLDER, or FOLDER:LABEL for that label's runs alone."""
    folder, colon, label = text.rpartition(":")
    if not colon:
        return Path(text), None
    if not folder or not label:
        raise argparse.ArgumentTypeError(f"{text!r} is neither FOLDER nor FOLDER:LABEL, e.g. docs/parity/runs:td3")
    return Path(folder), label


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument(
        "records",
        type=records_folder,
        nargs="*",
        default=[(Path("docs/study/runs"), None)],
        metavar="FOLDER[:LABEL]",
        help="records folders, each with all its labels or one (e.g. docs/parity/runs:td3); default docs/study/runs",
    )
    parser.add_argument("--policies", type=Path, required=True, help="the run directories with their policies")
    parser.add_argument("--out", type=Path, default=Path("trained"))
    parser.add_argument("--page", type=Path, default=Path("docs/trained.md"))
    parser.add_argument("--about", default=ABOUT, help="which agents these are, a Markdown clause for the page")
    parser.add_argument("--videos", type=Path, help="write each task's DP-SAC agent playing here (WebM)")
    parser.add_argument("--gif", nargs="*", default=[], metavar="TASK", help="and for these tasks a GIF too")
    parser.add_argument("--retrain", type=Path, metavar="DIR", help="retrain here the chosen runs lacking a policy")
    parser.add_argument("--workers", type=int, default=2, help="retrainings at a time, one core each (default: 2)")
    parser.add_argument(
        "--keep-unmatched",
        action="store_true",
        help="keep a retraining that parts from its record, scored by its own last evaluation (default: refuse it)",
    )
    args = parser.parse_args()
    if args.workers < 1:
        parser.error(f"--workers={args.workers} is invalid: must be at least 1")
    if args.gif and args.videos is None:
        parser.error("--gif needs --videos: the folder the GIFs go to")
    try:
        chosen = pick(args.records)
        filmed = sorted({c.run.env for c in chosen if c.run.label == "dpsac"})
        for task in args.gif:
            if task not in filmed:
                raise ConfigError(f"--gif {task} is invalid: the tasks with a DP-SAC agent are {', '.join(filmed)}")
        if args.retrain is not None:
            retrain_missing(chosen, args.policies, args.retrain, args.out, args.workers, args.keep_unmatched)
        agents = [copy_agent(c, args.policies, args.retrain, args.out) for c in chosen]
    except ConfigError as e:
        raise SystemExit(f"make_trained: {e}") from e
    # agents of this set no longer chosen; another set's folder below OUT (trained/1m/) is not one of them
    made = {d for d in args.out.glob("*/*") if (d / "agent.json").is_file()}
    for stale in made - {args.out / a["task"] / a["label"] for a in agents}:
        shutil.rmtree(stale)
    atomic_write_bytes(args.page, page(agents, args.out, args.page, args.videos, args.about).encode())
    for a in agents:
        print(f"{a['task']} {a['label']}: seed {a['seed']}, the median of {a['picked_from']}, {a['return_mean']:.1f}")
    if args.videos is not None:
        videos(agents, args.out, args.videos, args.gif)


if __name__ == "__main__":
    main()
