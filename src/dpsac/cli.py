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
from dpsac.cli_parsers import add_report_parser, add_reproduce_parser, add_study_parser, add_sweep_parser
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
from dpsac.config import Config, ConfigError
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
    add_sweep_parser(sub)
    add_report_parser(sub)
    add_study_parser(sub)
    add_reproduce_parser(sub)
    from dpsac import bench

    be = sub.add_parser(
        "bench",
        help="throughput against Stable-Baselines3 and SBX, and the update's FLOP floor",
        description=(bench.__doc__ or "").split("\n\n")[0],
    )
    bench.add_arguments(be)
    return parser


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
