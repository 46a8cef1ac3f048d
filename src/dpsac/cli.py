"""`dpsac train | eval | export | sweep | report | reproduce | study | bench`: the command line; train's flags are
generated from ``Config``, so that they and their defaults cannot drift from it."""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import types
import typing
from collections.abc import Sequence
from pathlib import Path
from typing import Any, Literal, NoReturn, get_args, get_origin

from dpsac import __version__
from dpsac.commands import (
    EXIT_BAD_INPUT,
    cmd_eval,
    cmd_export,
    cmd_report,
    cmd_reproduce,
    cmd_study,
    cmd_sweep,
    cmd_train,
)
from dpsac.config import ALGOS, IMPLS, Config, ConfigError, Device
from dpsac.export import FORMATS as EXPORT_FORMATS


def _flag(name: str) -> str:
    return "--" + name.replace("_", "-")


def _strip_optional(tp: Any) -> Any:
    """``int | None`` -> ``int``: None is the "resolved per task" default, not a value to type."""
    if get_origin(tp) in (typing.Union, types.UnionType):
        return next(a for a in get_args(tp) if a is not type(None))
    return tp


def add_config_arguments(parser: argparse.ArgumentParser) -> None:
    """One flag per Config field, with its help, default and the default's source."""
    hints = typing.get_type_hints(Config)
    groups = {
        "run": parser.add_argument_group("the run"),
        "table1": parser.add_argument_group("Table 1 hyperparameters (SAC, DP-SAC, TD3)"),
        "sac": parser.add_argument_group("SAC and DP-SAC (ambiguities A1-A4 of docs/specification.md)"),
        "td3": parser.add_argument_group("TD3"),
    }
    group_of = {"actor_lr": "table1", "init_alpha": "sac", "exploration_noise": "td3"}
    current = "run"
    for f in dataclasses.fields(Config):
        current = group_of.get(f.name, current)
        tp = _strip_optional(hints[f.name])
        source = f.metadata.get("source")
        default = list(f.default) if isinstance(f.default, tuple) else f.default
        # a None default is resolved per task or algorithm, and its help says how
        parts = ([] if default is None else [f"default: {default}"]) + ([f"from {source}"] if source else [])
        help_text = f.metadata["help"] + (f" ({'; '.join(parts)})" if parts else "")
        kwargs: dict[str, Any] = {"dest": f.name, "default": f.default, "help": help_text.replace("%", "%%")}
        if get_origin(tp) is Literal:
            kwargs.update(choices=list(get_args(tp)), metavar="{" + ",".join(get_args(tp)) + "}")
        elif tp is bool:
            kwargs["action"] = argparse.BooleanOptionalAction
        elif get_origin(tp) is tuple:
            kwargs.update(nargs="+", type=get_args(tp)[0], metavar="N")
        else:
            kwargs.update(type=tp, metavar=tp.__name__.upper())
        groups[current].add_argument(_flag(f.name), **kwargs)


def config_from_args(ns: argparse.Namespace) -> Config:
    values = {f.name: getattr(ns, f.name) for f in dataclasses.fields(Config)}
    values["hidden"] = tuple(values["hidden"])
    return Config(**values)


class _Parser(argparse.ArgumentParser):
    """Bad arguments are one line naming the value and where to look, exit code 2 (argparse prints its usage)."""

    def error(self, message: str) -> NoReturn:
        self.exit(EXIT_BAD_INPUT, f"{self.prog}: error: {message} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="dpsac",
        description="Dual-Policy Soft Actor-Critic, SAC and TD3 on Gymnasium continuous-control tasks.",
    )
    parser.add_argument("--version", action="version", version=f"dpsac {__version__}")
    sub = parser.add_subparsers(
        dest="command", required=True, metavar="{train,eval,export,sweep,report,reproduce,study,bench}"
    )

    tr = sub.add_parser("train", help="train one run into <out>/<env>/<algo>/seed_<k>/")
    add_config_arguments(tr)
    tr.add_argument(
        "--seeds",
        type=int,
        nargs="+",
        metavar="K",
        help="train these seeds together in one process, their networks stacked (a population); each writes "
        "its own <out>/<env>/<algo>/seed_<k>/ as a run alone would (instead of --seed)",
    )
    mode = tr.add_argument_group("an existing run directory")
    mode.add_argument("--resume", action="store_true", help="continue the run from its latest checkpoint")
    mode.add_argument("--overwrite", action="store_true", help="delete the run directory and start again")
    tr.add_argument("--no-progress", action="store_true", help="no progress bar (it is off anyway when not a TTY)")
    tr.add_argument("-q", "--quiet", action="store_true", help="log warnings only")

    ev = sub.add_parser("eval", help="run the final policy of a run directory for some episodes")
    ev.add_argument("run_dir", type=Path, help="a run directory (holding policy.json)")
    ev.add_argument("--episodes", type=int, default=10, help="episodes to run (default: 10)")
    ev.add_argument(
        "--seed",
        type=int,
        default=None,
        help="seed of the evaluation environment (default: the run's own evaluation seed)",
    )
    ev.add_argument(
        "--env",
        metavar="ID",
        help="the task to play (default: the registered Gymnasium id policy.json names); a task made by your own "
        "code, 'module:Name', is given here: dpsac never imports a module that a file names",
    )
    ev.add_argument("--json", action="store_true", help="print the result as one JSON object")
    vid = ev.add_argument_group("video (needs pip install 'dpsac[video]' and an offscreen OpenGL, see README)")
    vid.add_argument(
        "--video",
        type=Path,
        metavar="PATH",
        help="also render the episodes, headless, into this .mp4, .webm or .gif (a GIF keeps at most 25 frames a "
        "second; MUJOCO_GL: egl with a GPU, else osmesa)",
    )
    vid.add_argument(
        "--video-size",
        type=int,
        nargs=2,
        metavar=("WIDTH", "HEIGHT"),
        help="frame size in pixels (default: the task's own, 480 480 for MuJoCo)",
    )

    ex = sub.add_parser("export", help="write a run's deterministic policy as one ONNX or safetensors file")
    ex.add_argument("run_dir", type=Path, help="a run directory (holding policy.json), or a policy file")
    ex.add_argument("--format", choices=EXPORT_FORMATS, default="onnx", help="file format (default: onnx)")
    ex.add_argument(
        "--member",
        type=int,
        metavar="N",
        help="DP-SAC: export policy N alone (default: every member and the selection rule, or the run's "
        "--eval-policy member)",
    )
    ex.add_argument(
        "--out",
        type=Path,
        required=True,
        metavar="PATH",
        help="the file to write, ending in .onnx or .safetensors; its JSON description goes beside it under the "
        "same name ending in .json",
    )
    _add_sweep_parser(sub)
    _add_report_parser(sub)
    _add_study_parser(sub)
    _add_reproduce_parser(sub)
    from dpsac import bench

    be = sub.add_parser(
        "bench",
        help="throughput against Stable-Baselines3 and SBX, and the update's FLOP floor",
        description=(bench.__doc__ or "").split("\n\n")[0],
    )
    bench.add_arguments(be)
    return parser


def _add_sweep_parser(sub: Any) -> None:
    from dpsac.sweep import BACKENDS, PRESETS

    sw = sub.add_parser(
        "sweep",
        help="train the grid algorithms x tasks x seeds (x variants); rerun the same command to resume it",
        description="Train every run of the grid, each in a process of its own (or, with --population N, N seeds "
        "of a configuration together in one). Rerun the same command to go on: runs that are done are skipped, "
        "unfinished ones resume from their checkpoints.",
    )
    _add_grid_arguments(sw.add_argument_group("the grid"), PRESETS)
    _add_backend_arguments(sw.add_argument_group("where the runs run"), BACKENDS)
    _add_slurm_arguments(sw.add_argument_group("slurm (--backend slurm)"))
    look = sw.add_argument_group("looking, without training")
    look.add_argument(
        "--status",
        type=Path,
        metavar="DIR",
        help="list every run under DIR (done, running, interrupted, failed or pending) with its last evaluation",
    )
    look.add_argument("--dry-run", action="store_true", help="say what each run of the grid would do, train nothing")


def _add_grid_arguments(grid: Any, presets: Any) -> None:
    grid.add_argument("--algos", nargs="+", choices=ALGOS, metavar="ALGO", help="algorithms, of: dpsac sac td3")
    grid.add_argument("--envs", nargs="+", metavar="ENV", help="Gymnasium task ids, e.g. Hopper-v5 Walker2d-v5")
    grid.add_argument("--seeds", nargs="+", type=int, metavar="N", help="seeds, e.g. 0 1 2")
    grid.add_argument(
        "--preset",
        choices=list(presets),
        help="paper: dpsac sac td3 x Ant/HalfCheetah/Hopper/Walker2d-v5 x seeds 0-4 with Table 1's settings; "
        "--algos, --envs or --seeds given replace that axis",
    )
    grid.add_argument(
        "--impls",
        nargs="+",
        choices=IMPLS,
        default=["dpsac"],
        metavar="IMPL",
        help="who trains each run, of: dpsac sb3 (default: dpsac). sb3: Stable-Baselines3's sac or td3 at the same "
        "settings, evaluated by dpsac's protocol under the label sb3-<algo>, for parity checks "
        "(pip install 'dpsac[bench]')",
    )
    grid.add_argument("--out", default="runs", help="root of the run directories (default: runs)")
    grid.add_argument(
        "--set",
        dest="overrides",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="a configuration value for every run, by its name in `dpsac train --help` (total_steps or "
        "total-steps), e.g. --set total_steps=200000 --set select=max-logp; repeatable",
    )
    grid.add_argument(
        "--variants",
        nargs="+",
        default=[],
        metavar="NAME=KEY=VALUE,...",
        help="an ablation axis: each variant, with its overrides, is its own label in <out>/<env>/<label>/seed_<k> "
        "(NAME, or <algo>-NAME with several algos), e.g. min=select=min-logp max=select=max-logp",
    )


def _add_backend_arguments(where: Any, backends: Any) -> None:
    where.add_argument(
        "--backend",
        choices=backends,
        default="local",
        help="local: worker processes on this machine (default); ray: one Ray task per run (pip install "
        "'dpsac[ray]'); slurm: one Slurm job per run, as a job array (pip install 'dpsac[slurm]')",
    )
    where.add_argument(
        "--workers",
        type=int,
        help="local: runs (or populations) at once (default: usable cores / --cpus-per-run)",
    )
    where.add_argument(
        "--cpus-per-run",
        type=int,
        default=1,
        help="cores and XLA threads of each run; local workers are pinned to their cores (default: 1)",
    )
    where.add_argument(
        "--gpus-per-run",
        type=float,
        default=0.0,
        help="ray: GPUs per run, fractions too; slurm: whole GPUs per job (default: 0)",
    )
    where.add_argument(
        "--population",
        type=int,
        default=1,
        metavar="N",
        help="train the seeds of each configuration (same task, algo/label and overrides) N at a time as one "
        "population in one worker process or Ray task, their networks stacked as in `dpsac train --seeds`; each "
        "seed still writes its own run directory, and --cpus-per-run and --gpus-per-run are per population. On "
        "CPU one run per core (1, the default) is usually fastest; on a GPU a population batches the seeds' "
        "updates into one call, so a few processes keep it busy",
    )
    where.add_argument(
        "--address",
        help="ray: the cluster to join, e.g. auto or HOST:6379 (default: start a private Ray on 127.0.0.1)",
    )


def _add_slurm_arguments(sl: Any) -> None:
    sl.add_argument("--slurm-partition", metavar="NAME", help="the partition of the jobs (default: Slurm's default)")
    sl.add_argument(
        "--slurm-time",
        metavar="TIME",
        help="each job's time limit in Slurm's --time formats, e.g. 90 (minutes), 12:00:00, 1-12 (default: "
        "1-00:00:00); a job near its limit checkpoints its runs and requeues itself",
    )
    sl.add_argument("--slurm-mem", metavar="SIZE", help="memory per job, e.g. 8G (default: the partition's)")
    sl.add_argument(
        "--slurm-array-parallelism", type=int, metavar="N", help="at most N jobs of the array at once (default: all)"
    )
    sl.add_argument(
        "--slurm-option",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="any other sbatch option, without its dashes, e.g. --slurm-option qos=high --slurm-option account=rl",
    )
    sl.add_argument(
        "--wait",
        action="store_true",
        help="wait for the jobs to end and report each run (default: return once submitted)",
    )


def _add_study_parser(sub: Any) -> None:
    st = sub.add_parser(
        "study",
        help="a pre-registered comparison from its plan file: check it, write its page, follow its runs",
        description="A plan file (TOML) fixes a study's tasks, labels, seeds, budget, code commit, scores, "
        "statistics and verdict rule before any run; see docs/experiments.md (Pre-registered studies).",
    )
    st.add_argument(
        "action",
        choices=["check", "plan", "status", "report"],
        help="check: validate the plan and print what "
        "it runs and costs; plan: write its plan.md, to commit before the first run; status: each "
        "run's state and step, what is left and how long it will take; report: the verdicts by the plan's rule, "
        "from the committed records alone, once every run is done",
    )
    st.add_argument("plan", type=Path, help="the plan file, e.g. docs/study/walker2d-1m/plan.toml")
    st.add_argument(
        "--rates-from",
        type=Path,
        nargs="+",
        default=[Path("docs")],
        metavar="DIR",
        help="where the finished runs whose training rates estimate the cost are (default: docs)",
    )
    st.add_argument(
        "--out",
        type=Path,
        help="plan: the page to write (default: plan.md beside the plan file); report: the directory of the "
        "results page (default: report/ beside the plan file)",
    )
    st.add_argument("--interim", action="store_true", help="report before every run is done, every page saying so")
    st.add_argument("--no-figures", dest="figures", action="store_false", help="report: tables and summary.json only")


def _add_report_parser(sub: Any) -> None:
    from dpsac.report import DEFAULT_BUDGETS

    rp = sub.add_parser(
        "report",
        help="Figure 4, Table 2 and rliable statistics from run directories (pip install 'dpsac[report]')",
        description="Read run directories (never the agents) and write curves.png/pdf, table.md/tex, "
        "aggregate.md/png/pdf and summary.json.",
    )
    rp.add_argument("runs", type=Path, help="root of the run directories, <runs>/<env>/<label>/seed_<k>/")
    rp.add_argument("--out", type=Path, default=Path("report"), help="directory to write into (default: report)")
    rp.add_argument(
        "--bootstrap-band", action="store_true", help="also shade each curve's 95%% bootstrap CI of the mean"
    )
    rp.add_argument("--bootstrap-reps", type=int, default=2000, help="bootstrap resamples (default: 2000)")
    rp.add_argument(
        "--budgets",
        nargs="+",
        type=int,
        default=list(DEFAULT_BUDGETS),
        metavar="STEPS",
        help="fixed budgets of Table 2, where reached (default: 100000 300000 1000000)",
    )
    for kind, default in (("random", "D4RL's random-policy"), ("reference", "D4RL's expert")):
        rp.add_argument(
            f"--{kind}-score",
            dest=f"{kind}_scores",
            action="append",
            default=[],
            metavar="ENV=RETURN",
            help=f"{kind} return of a task for the normalised scores, by id or name (Hopper-v5=... or "
            f"Hopper=...); repeatable (default: {default} returns for Ant, HalfCheetah, Hopper, Walker2d)",
        )
    rp.add_argument(
        "--compare",
        nargs="+",
        default=[],
        metavar="A:B",
        help="label pairs to compare on each task at each budget, into compare.md: means, IQMs, the difference "
        "A - B with its 95%% stratified-bootstrap interval, IQM(A) / IQM(B) with its interval and the permutation "
        "p-value of IQM(A) - IQM(B); e.g. sac:sb3-sac dpsac:sac",
    )
    rp.add_argument(
        "--compare-window",
        type=int,
        default=0,
        metavar="STEPS",
        help="score each seed in compare.md and aggregate.md by the mean of its evaluations in (budget - STEPS, "
        "budget], less at the mercy of one evaluation's noise (default: 0, the one evaluation at the budget)",
    )
    rp.add_argument("--seed", type=int, default=0, help="seed of the bootstraps (default: 0)")
    rp.add_argument(
        "--no-figures",
        dest="figures",
        action="store_false",
        help="write the tables and summary.json only, with the same numbers: no figure is drawn (seconds each)",
    )


def _add_reproduce_parser(sub: Any) -> None:
    rr = sub.add_parser(
        "reproduce",
        help="train a run again from its config.json and compare its eval.csv and progress.csv with the record's",
        description="Train the run again with its own seed and settings, in a temporary directory, and compare "
        "every row of eval.csv and progress.csv both should hold with the record's, less the clocks. Exit status: "
        "0 identical, 1 a difference, 2 bad input.",
    )
    rr.add_argument("run_dir", type=Path, help="a run directory (holding config.json, eval.csv, progress.csv)")
    rr.add_argument(
        "--until",
        type=int,
        metavar="STEP",
        help="train up to this step and compare the rows up to it (default: the whole run, its total_steps)",
    )
    rr.add_argument(
        "--env",
        metavar="ID",
        help="the task (default: the registered Gymnasium id config.json names); a task made by your own code, "
        "'module:Name', is given here: dpsac never imports a module that a file names",
    )
    rr.add_argument(
        "--threads",
        type=int,
        default=1,
        metavar="N",
        help="CPU threads for XLA, which do not move a CPU's digits (default: 1, as sweeps run)",
    )
    rr.add_argument(
        "--device",
        choices=get_args(Device),
        help="where JAX runs (default: the run's own; cpu for a run that ran on the CPU)",
    )
    rr.add_argument(
        "--keep",
        type=Path,
        metavar="DIR",
        help="train into this new or empty directory and keep it (default: a temporary directory, removed)",
    )
    rr.add_argument("--no-progress", action="store_true", help="no progress bar (it is off anyway when not a TTY)")
    rr.add_argument("-q", "--quiet", action="store_true", help="log warnings only")


class _TqdmHandler(logging.Handler):
    """Log lines that do not break the progress bar."""

    def emit(self, record: logging.LogRecord) -> None:
        from tqdm import tqdm

        tqdm.write(self.format(record), file=sys.stderr)


def _setup_logging(quiet: bool) -> None:
    handler = _TqdmHandler()
    handler.setFormatter(logging.Formatter("[dpsac] %(message)s"))
    logger = logging.getLogger("dpsac")
    logger.handlers[:] = [handler]
    logger.setLevel(logging.WARNING if quiet else logging.INFO)
    logger.propagate = False


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = list(sys.argv[1:] if argv is None else argv)
    ns = parser.parse_args(args)
    # --seed's default (0) cannot tell "not given" from "--seed 0": look at the arguments themselves
    ns.seed_given = any(a == "--seed" or a.startswith("--seed=") for a in args)
    _setup_logging(getattr(ns, "quiet", False))
    try:
        if ns.command == "train":
            return cmd_train(ns, config_from_args(ns))
        if ns.command == "export":
            return cmd_export(ns)
        if ns.command == "sweep":
            return cmd_sweep(ns)
        if ns.command == "study":
            return cmd_study(ns)
        if ns.command == "report":
            return cmd_report(ns)
        if ns.command == "reproduce":
            return cmd_reproduce(ns)
        if ns.command == "bench":
            from dpsac import bench

            return bench.run(ns)
        return cmd_eval(ns)
    except ConfigError as e:
        print(f"dpsac: error: {e}", file=sys.stderr)
        return EXIT_BAD_INPUT


if __name__ == "__main__":
    sys.exit(main())
