"""Write the command-line reference from the code, so that it cannot drift from it.

    python scripts/cli_reference.py           rewrite docs/cli.md and the `dpsac train` table of docs/training.md
    python scripts/cli_reference.py --check   exit 1, naming the stale file, if either is out of date

docs/cli.md: every subcommand of ``dpsac.cli.build_parser()`` with every option. docs/training.md: the table of
``dpsac train`` options, one row per ``dpsac.config.Config`` field, between the two marker lines below.
"""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import Any

from dpsac.cli import add_config_arguments, build_parser
from dpsac.config import Config

ROOT = Path(__file__).resolve().parent.parent
CLI_MD = ROOT / "docs" / "cli.md"
TRAINING_MD = ROOT / "docs" / "training.md"
BEGIN = "<!-- begin: dpsac train options, written by scripts/cli_reference.py from Config; do not edit -->"
END = "<!-- end: dpsac train options -->"


def _md(text: str) -> str:
    """Plain text as a Markdown table cell: no pipes, and <out>-style names shown rather than taken for HTML."""
    return " ".join(text.split()).replace("|", "\\|").replace("<", "&lt;").replace(">", "&gt;")


def _subcommands(parser: argparse.ArgumentParser) -> dict[str, tuple[str, argparse.ArgumentParser]]:
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            return {name: (helps.get(name, ""), sub) for name, sub in action.choices.items()}
    return {}


def _option_row(formatter: argparse.HelpFormatter, action: argparse.Action) -> str:
    if action.option_strings:
        args = "" if action.nargs == 0 else " " + formatter._format_args(action, action.dest.upper())
        name = ", ".join(f"`{s}{args}`" for s in action.option_strings)
    else:
        name = f"`{formatter._format_args(action, action.dest)}`"
    return f"| {name} | {_md(formatter._expand_help(action))} |"


def cli_markdown() -> str:
    parser = build_parser()
    lines = [
        "# Command-line reference",
        "",
        "Written by `scripts/cli_reference.py` from `dpsac.cli.build_parser()` (the `dpsac train` options from",
        "`dpsac.config.Config`); a test fails when this page is out of date. `dpsac --version` prints the version.",
    ]
    for name, (summary, sub) in _subcommands(parser).items():
        formatter = sub._get_formatter()
        lines += ["", f"## dpsac {name}", "", _md(summary) + "."]
        for group in sub._action_groups:
            actions = [a for a in group._group_actions if a.help != argparse.SUPPRESS and a.dest != "help"]
            if not actions:
                continue
            title = {"positional arguments": "arguments", "options": "options"}.get(group.title or "", group.title)
            lines += ["", f"### {title}", "", "| option | meaning |", "|---|---|"]
            lines += [_option_row(formatter, a) for a in actions]
    return "\n".join(lines) + "\n"


def train_table() -> str:
    """One row per Config field: the flag, its default, where the default comes from, what it means."""
    flags = argparse.ArgumentParser()
    add_config_arguments(flags)
    by_dest = {a.dest: a for a in flags._actions}
    rows = ["| flag | default | from | meaning |", "|---|---|---|---|"]
    for f in dataclasses.fields(Config):
        action = by_dest[f.name]
        flag = " / ".join(f"`{s}`" for s in action.option_strings)
        default: Any = f.default
        shown: str
        if default is None:  # resolved per task or algorithm: the meaning says how
            shown = "see meaning"
        elif isinstance(default, bool):
            shown = "on" if default else "off"
        elif isinstance(default, tuple):
            shown = " ".join(map(str, default))
        elif isinstance(default, int):
            shown = f"{default:,}"
        else:
            shown = str(default)
        rows.append(f"| {flag} | {_md(shown)} | {_md(f.metadata.get('source', ''))} | {_md(f.metadata['help'])} |")
    return "\n".join(rows) + "\n"


def page_with_table(page: str) -> str:
    """The training page with the table between its marker lines written anew."""
    if BEGIN not in page or END not in page:
        raise SystemExit(f"{TRAINING_MD} lacks the marker lines {BEGIN!r} ... {END!r}")
    head, rest = page.split(BEGIN, 1)
    _, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{train_table()}{END}{tail}"


def main(argv: list[str]) -> int:
    expected = {CLI_MD: cli_markdown(), TRAINING_MD: page_with_table(TRAINING_MD.read_text())}
    if "--check" in argv:
        stale = [p for p, text in expected.items() if not p.exists() or p.read_text() != text]
        for p in stale:
            print(f"{p.relative_to(ROOT)} is out of date: run python scripts/cli_reference.py", file=sys.stderr)
        return 1 if stale else 0
    for p, text in expected.items():
        p.parent.mkdir(exist_ok=True)
        p.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
