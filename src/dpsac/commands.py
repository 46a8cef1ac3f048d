"""What each subcommand does once its arguments are parsed: ``dpsac train | eval | export | sweep | report |
reproduce``."""

from __future__ import annotations

import argparse
import contextlib
import json
import sys
from pathlib import Path
from typing import Any

from dpsac.config import Config, ConfigError

EXIT_BAD_INPUT, EXIT_DIVERGED = 2, 3


def cmd_train(ns: argparse.Namespace, cfg: Config) -> int:
    from dpsac.runs import CheckpointWriteError, DivergenceError, Interrupted
    from dpsac.runs.files import WriteError
    from dpsac.train.start import train_population

    if ns.seeds is not None and getattr(ns, "seed_given", cfg.seed != 0):
        raise ConfigError(f"--seed {cfg.seed} and --seeds {' '.join(map(str, ns.seeds))} conflict: give one")
    try:
        run_dirs = train_population(
            cfg,
            [cfg.seed] if ns.seeds is None else ns.seeds,
            resume=ns.resume,
            overwrite=ns.overwrite,
            progress=not ns.no_progress,
        )
    except DivergenceError as e:
        print(f"dpsac: {e}", file=sys.stderr)
        return EXIT_DIVERGED
    except (CheckpointWriteError, WriteError) as e:  # a full disk, say: the run is resumable once there is room
        print(f"dpsac: {e}", file=sys.stderr)
        return 1
    except (Interrupted, KeyboardInterrupt) as e:
        return _stopped(e, "; continue the run with the same command and --resume")
    print("\n".join(map(str, run_dirs)))
    return 0


def _stopped(e: BaseException, then: str = "") -> int:
    """A command stopped by a signal (exit status 128 + its number, said by the ``Interrupted``) or Ctrl-C (130)."""
    from dpsac.runs import Interrupted

    if isinstance(e, Interrupted):
        print(f"dpsac: {e}", file=sys.stderr)
        return 128 + e.signum
    print(f"dpsac: interrupted{then}", file=sys.stderr)
    return 130


def cmd_eval(ns: argparse.Namespace) -> int:
    import numpy as np

    from dpsac.envs import _make_raw, check_spaces, task_from_file
    from dpsac.evaluate import eval_seed, run_episodes
    from dpsac.policy import load_policy

    if ns.episodes <= 0:
        raise ConfigError(f"episodes={ns.episodes} is invalid: must be a positive integer")
    if ns.seed is not None and ns.seed < 0:
        raise ConfigError(f"seed={ns.seed} is invalid: must be an integer >= 0")
    if not ns.run_dir.is_dir():
        raise ConfigError(f"run_dir={str(ns.run_dir)!r} is invalid: not a directory")
    policy = load_policy(ns.run_dir)
    # the task is the user's (--env) or a registered id the policy names: never a module a file names
    env_id = ns.env or task_from_file(policy.meta["env"], repr(str(ns.run_dir / "policy.json")))
    if ns.video is not None:
        from dpsac import video

        video.check_path(ns.video)
        env = video.render_env(env_id, ns.video_size)
    else:
        env = _make_raw(env_id)
    spaces = check_spaces(env_id, env)
    if (spaces.obs_dim, spaces.act_dim) != (policy.meta["obs_dim"], policy.meta["act_dim"]):
        raise ConfigError(f"the policy in {str(ns.run_dir)!r} does not fit {env_id}'s spaces")
    seed = eval_seed(run_seed(ns.run_dir)) if ns.seed is None else ns.seed
    if ns.video is not None:
        with video.record(env, ns.video) as recorder:
            returns, lengths = run_episodes(policy, recorder, ns.episodes, seed)
    else:
        returns, lengths = run_episodes(policy, env, ns.episodes, seed)
    result = {
        "run_dir": str(ns.run_dir),
        "env": env_id,
        "step": policy.meta.get("step"),
        "episodes": ns.episodes,
        "return_mean": float(np.mean(returns)),
        "return_std": float(np.std(returns)),
        "returns": returns,
        "lengths": lengths,
        **({"video": str(ns.video), "frames": recorder.frames} if ns.video is not None else {}),
    }
    if ns.json:
        print(json.dumps(result))
    else:
        for i, (r, n) in enumerate(zip(returns, lengths, strict=True)):
            print(f"episode {i + 1}: return {r:.2f}, length {n}")
        print(
            f"{env_id} {policy.meta['algo']} (step {policy.meta.get('step')}): return "
            f"{result['return_mean']:.2f} +- {result['return_std']:.2f} over {ns.episodes} episodes"
        )
        if ns.video is not None:
            print(f"video: {ns.video} ({recorder.frames} frames)")
    return 0


def run_seed(run_dir: Path) -> int:
    """The seed a run trained with, from its config.json (0 where it has none, as a bare policy folder)."""
    from dpsac.runs import read_json

    path = run_dir / "config.json"
    if not path.exists():
        return 0
    try:
        seed = read_json(path)["config"]["seed"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(f"{str(path)!r} is damaged ({type(e).__name__}: {e}): give the evaluation --seed") from e
    if not (isinstance(seed, int) and not isinstance(seed, bool) and seed >= 0):
        raise ConfigError(f"{str(path)!r} is damaged: its seed is {seed!r}, not an integer >= 0")
    return seed


def cmd_export(ns: argparse.Namespace) -> int:
    from dpsac.export import export

    path, description = export(ns.run_dir, ns.format, ns.out, ns.member)
    print(f"{path}\n{description}")
    return 0


def _slurm_options(ns: argparse.Namespace) -> Any:
    """SlurmOptions from the --slurm-* flags and --wait, or None where none was given (and not --backend slurm)."""
    from dpsac.sweep.slurm import SlurmOptions, parse_option

    given = [ns.slurm_partition, ns.slurm_time, ns.slurm_mem, ns.slurm_array_parallelism, ns.slurm_option, ns.wait]
    if ns.backend != "slurm" and not any(v for v in given):
        return None
    return SlurmOptions(
        partition=ns.slurm_partition,
        time=ns.slurm_time or SlurmOptions.time,
        mem=ns.slurm_mem,
        array_parallelism=ns.slurm_array_parallelism,
        options=dict(parse_option(o) for o in ns.slurm_option),
        wait=ns.wait,
    )


def cmd_sweep(ns: argparse.Namespace) -> int:
    from dpsac import sweep

    if ns.status is not None:
        print(sweep.format_status(sweep.statuses(ns.status)))
        return 0
    plan = sweep.plan(
        out=ns.out,
        algos=ns.algos,
        envs=ns.envs,
        seeds=ns.seeds,
        preset=ns.preset,
        overrides=sweep.parse_overrides(ns.overrides),
        variants=[sweep.parse_variant(v) for v in ns.variants],
        impls=ns.impls,
        cpus_per_run=ns.cpus_per_run,
        population=ns.population,
    )
    where = dict(
        backend=ns.backend,
        workers=ns.workers,
        address=ns.address,
        gpus_per_run=ns.gpus_per_run,
        slurm=_slurm_options(ns),
    )
    sweep.check_backend(**where)
    if ns.dry_run:
        print(sweep.describe(plan))
        return 0
    result = sweep.run(plan, **where)
    print(result.summary())
    return result.exit_code


def cmd_report(ns: argparse.Namespace) -> int:
    from dpsac.report import ReportOptions, make_report, parse_scores
    from dpsac.report.compare import parse_pairs

    options = ReportOptions(
        bootstrap_band=ns.bootstrap_band,
        reps=ns.bootstrap_reps,
        budgets=tuple(ns.budgets),
        random_scores=parse_scores("random", ns.random_scores),
        reference_scores=parse_scores("reference", ns.reference_scores),
        seed=ns.seed,
        compare=tuple(parse_pairs(ns.compare)),
        compare_window=ns.compare_window,
        figures=ns.figures,
    )
    summary = make_report(ns.runs, ns.out, options)
    for warning in summary["provenance"]["warnings"]:
        print(f"warning: {warning}", file=sys.stderr)
    for note in summary["notes"] + summary["aggregate_notes"] + summary["compare_notes"]:
        print(f"note: {note}", file=sys.stderr)
    print(f"{ns.out}: " + ", ".join(summary["files"]))
    return 0


def cmd_reproduce(ns: argparse.Namespace) -> int:
    from dpsac import reproduce
    from dpsac.train import Interrupted

    record = reproduce.read_record(ns.run_dir, ns.env)
    until = reproduce.check_until(record, ns.until)
    for line in reproduce.notes(record):
        print(line, flush=True)  # before the training, which takes a while
    seeds = f"with its population, seeds {' '.join(map(str, record.population))}" if record.population else "alone"
    print(f"training {ns.run_dir} again up to step {until} of {record.cfg.total_steps}, {seeds}", flush=True)
    try:
        verdict = reproduce.reproduce(
            record, until, threads=ns.threads, device=ns.device, keep=ns.keep, progress=not ns.no_progress
        )
    except (Interrupted, KeyboardInterrupt) as e:
        return _stopped(e)
    print("\n".join(verdict.lines))
    return 0 if verdict.identical else 1


def cmd_study(ns: argparse.Namespace) -> int:
    from dpsac import study

    plan = study.load_plan(ns.plan)
    if ns.action == "check":
        print(study.check(plan, ns.rates_from))
    elif ns.action == "plan":
        out = ns.out or ns.plan.with_name("plan.md")
        print(f"{study.write_plan_page(plan, out)}: commit it with {ns.plan} before the first run")
    elif ns.action == "report":
        from dpsac.study.report import study_report

        out = ns.out or ns.plan.parent / "report"  # beside the plan, never over a page written by hand
        records = study.repository(plan).resolve() / plan.records
        with contextlib.suppress(ValueError):  # the pages name the records as the user reaches them from here
            records = records.relative_to(Path.cwd().resolve())
        summary = study_report(plan, records, out, ns.interim, ns.figures, ns.readme)
        for env, task in sorted(summary["study"]["tasks"].items()):
            print(f"{env}: {task['verdict']}")
        print(f"{out / 'README.md'}" + (" (interim)" if summary["study"]["interim"] else ""))
    elif ns.action == "run":
        from dpsac.study.run import run

        return run(plan, study.repository(plan), _backend_args(ns), ns.python, ns.dry_run)
    else:
        print(study.status(plan, ns.rates_from))
    return 0


def _backend_args(ns: argparse.Namespace) -> list[str]:
    """`dpsac study run`'s backend options as the sweep's."""
    if ns.backend == "local":
        return []
    out = ["--backend", ns.backend] + (["--address", ns.address] if ns.address else [])
    if ns.backend == "slurm":
        for key in ("partition", "time", "mem", "array_parallelism"):
            if getattr(ns, f"slurm_{key}") is not None:
                out += [f"--slurm-{key.replace('_', '-')}", str(getattr(ns, f"slurm_{key}"))]
        out += [f"--slurm-option={o}" for o in ns.slurm_option] + ["--wait"]
    return out
