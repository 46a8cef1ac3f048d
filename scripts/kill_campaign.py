"""Kill real training runs at random moments, resume them, and count what was lost or duplicated.

    python scripts/kill_campaign.py                      # 20 kills of one run, 10 of a 2-run sweep
    python scripts/kill_campaign.py --kills 3 --sweep-kills 0 --steps 1000   # the CI subset

Each kill is a SIGKILL (no chance to clean up) at a random moment of a real Hopper-v5 run; after each one,
the run directory's files are checked (complete rows only, no step twice, a loadable checkpoint), and
the run is resumed with --resume. At the end every evaluation and progress row must be there exactly once, and
equal, in every column but the clocks, to the row of the same run trained again without a kill (a resume goes
on with the interrupted episode). Prints the counts and exits non-zero if any row was lost, duplicated or
differs.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

EVAL_EVERY, LOG_EVERY, CHECKPOINT_EVERY = 250, 100, 200
TINY = [
    "--exploration-steps",
    "200",
    "--batch-size",
    "64",
    "--hidden",
    "32",
    "32",
    "--eval-every",
    str(EVAL_EVERY),
    "--eval-episodes",
    "1",
    "--log-every",
    str(LOG_EVERY),
    "--checkpoint-every",
    str(CHECKPOINT_EVERY),
]


@dataclass
class Counts:
    kills: int = 0
    resumes: int = 0
    torn_rows_seen: int = 0  # a kill mid-write: tolerated on disk, and dropped by the resume
    rows_lost: int = 0
    rows_duplicated: int = 0
    bad_checkpoints: int = 0
    rows_compared: int = 0  # with the run trained without a kill
    rows_differ: int = 0
    problems: list[str] = field(default_factory=list)


def rows(path: Path) -> tuple[list[int], bool]:
    """The steps of a CSV's complete rows, and whether its last line is torn."""
    if not path.exists():
        return [], False
    text = path.read_text()
    lines = text.split("\n")
    torn = lines[-1] != ""
    return [int(float(ln.split(",", 1)[0])) for ln in lines[1:-1] if ln], torn


def check_after_kill(run_dir: Path, counts: Counts) -> None:
    from dpsac.runs import find_checkpoint, load_checkpoint

    for name in ("eval.csv", "progress.csv"):
        steps, torn = rows(run_dir / name)
        counts.torn_rows_seen += torn
        dup = len(steps) - len(set(steps))
        if dup or steps != sorted(steps):
            counts.problems.append(f"{run_dir}/{name}: steps out of order or repeated after a kill: {steps}")
    if find_checkpoint(run_dir) is not None:
        try:
            load_checkpoint(run_dir)
        except Exception as e:  # the campaign reports every failure rather than stopping at the first
            counts.bad_checkpoints += 1
            counts.problems.append(f"{run_dir}: no loadable checkpoint after a kill: {e}")


def check_final(run_dir: Path, total: int, counts: Counts) -> None:
    for name, every in (("eval.csv", EVAL_EVERY), ("progress.csv", LOG_EVERY)):
        steps, torn = rows(run_dir / name)
        expected = list(range(every, total + 1, every))
        if total % every:
            expected.append(total)
        counts.rows_lost += len(set(expected) - set(steps))
        counts.rows_duplicated += len(steps) - len(set(steps))
        if torn:
            counts.problems.append(f"{run_dir}/{name} ends in a torn line")
    status = json.loads((run_dir / "status.json").read_text())
    if status["state"] != "done":
        counts.problems.append(f"{run_dir}: final state {status['state']!r}")


CLOCKS = ("wall_time", "sps")


def compare_with_whole(killed: Path, whole: Path, counts: Counts) -> None:
    """Every row of ``killed``'s logs against ``whole``'s (the same run, never killed), less the clocks."""
    import csv

    for name in ("eval.csv", "progress.csv"):
        with open(killed / name, newline="") as a, open(whole / name, newline="") as b:
            ra, rb = list(csv.DictReader(a)), list(csv.DictReader(b))
        for x, y in zip(ra, rb, strict=False):
            counts.rows_compared += 1
            diff = [k for k in x if k not in CLOCKS and x[k] != y.get(k)]
            if diff:
                counts.rows_differ += 1
                if counts.rows_differ <= 3:
                    counts.problems.append(f"{killed}/{name} step {x['step']}: {diff[0]} {x[diff[0]]} != {y[diff[0]]}")
        if len(ra) != len(rb):
            counts.problems.append(f"{killed}/{name}: {len(ra)} rows, the run never killed {len(rb)}")


def campaign(cmd: list[str], run_dirs: list[Path], kills: int, total: int, rng: random.Random) -> Counts:
    counts = Counts()
    env = {**os.environ, "JAX_PLATFORMS": "cpu"}
    while True:
        proc = subprocess.Popen(
            cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, start_new_session=True, text=True
        )  # its own process group: a sweep's workers die too
        if counts.kills < kills:
            # between the start (imports, compile) and well into training
            time.sleep(rng.uniform(1.5, 7.0))
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
                counts.kills += 1
                for d in run_dirs:
                    check_after_kill(d, counts)
                counts.resumes += 1
                continue
        _, err = proc.communicate()
        if proc.returncode != 0:
            counts.problems.append(f"a run ended with exit code {proc.returncode}: {err.strip()[-500:]}")
        if all(
            (d / "status.json").exists() and json.loads((d / "status.json").read_text())["state"] == "done"
            for d in run_dirs
        ):
            break
        if proc.returncode != 0:
            break
    for d in run_dirs:
        check_final(d, total, counts)
    return counts


def report(title: str, c: Counts) -> bool:
    print(
        f"{title}: kills {c.kills}, resumes {c.resumes}, rows lost {c.rows_lost}, rows duplicated "
        f"{c.rows_duplicated}, torn rows seen after kills {c.torn_rows_seen}, unloadable checkpoints "
        f"{c.bad_checkpoints}, rows compared with the run never killed {c.rows_compared}, rows that differ "
        f"{c.rows_differ}"
    )
    for p in c.problems:
        print(f"  problem: {p}")
    clean = c.rows_lost == 0 and c.rows_duplicated == 0 and c.bad_checkpoints == 0 and c.rows_differ == 0
    return clean and c.rows_compared > 0 and not c.problems


def whole_run(cmd: list[str], counts: Counts) -> None:
    """The campaign's command once more, into another directory, never killed."""
    proc = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, "JAX_PLATFORMS": "cpu"})
    if proc.returncode != 0:
        counts.problems.append(f"the run never killed ended with exit code {proc.returncode}: {proc.stderr[-500:]}")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--kills", type=int, default=20, help="kills of the single run (default: 20)")
    ap.add_argument("--sweep-kills", type=int, default=10, help="kills of the 2-run sweep (default: 10)")
    ap.add_argument("--steps", type=int, default=6_000, help="environment steps of each run (default: 6000)")
    ap.add_argument("--seed", type=int, default=0, help="seed of the kill moments (default: 0)")
    ap.add_argument("--out", type=Path, default=None, help="where the runs go (default: a temporary directory)")
    args = ap.parse_args()
    rng = random.Random(args.seed)
    out = args.out or Path(tempfile.mkdtemp(prefix="dpsac-kill-campaign-"))
    dpsac = [sys.executable, "-m", "dpsac.cli"]
    ok = True
    if args.kills > 0:

        def single(root: Path) -> list[str]:
            steps = ["--total-steps", str(args.steps), *TINY, "--out", str(root), "--resume", "--no-progress", "-q"]
            return [*dpsac, "train", "--algo", "dpsac", "--env", "Hopper-v5", *steps]

        t = time.time()
        run = Path("Hopper-v5") / "dpsac" / "seed_0"
        c = campaign(single(out / "single"), [out / "single" / run], args.kills, args.steps, rng)
        whole_run(single(out / "single-whole"), c)
        compare_with_whole(out / "single" / run, out / "single-whole" / run, c)
        ok &= report(f"single run ({time.time() - t:.0f} s)", c)
    if args.sweep_kills > 0:
        swept = out / "sweep"
        sets = [
            f"{k}={v}"
            for k, v in [
                ("total_steps", args.steps),
                ("exploration_steps", 200),
                ("batch_size", 64),
                ("hidden", "32,32"),
                ("eval_every", EVAL_EVERY),
                ("eval_episodes", 1),
                ("log_every", LOG_EVERY),
                ("checkpoint_every", CHECKPOINT_EVERY),
            ]
        ]

        def sweep(root: Path) -> list[str]:
            grid = ["--algos", "sac", "dpsac", "--envs", "Hopper-v5", "--seeds", "0", "--workers", "2"]
            return [*dpsac, "sweep", *grid, "--out", str(root), *[a for s in sets for a in ("--set", s)]]

        t = time.time()
        runs = [Path("Hopper-v5") / a / "seed_0" for a in ("sac", "dpsac")]
        c = campaign(sweep(swept), [swept / r for r in runs], args.sweep_kills, args.steps, rng)
        whole_run(sweep(out / "sweep-whole"), c)
        for r in runs:
            compare_with_whole(swept / r, out / "sweep-whole" / r, c)
        ok &= report(f"2-run sweep ({time.time() - t:.0f} s)", c)
    print(f"runs in {out}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
