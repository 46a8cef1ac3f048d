"""The documentation runs as written: the pages' runnable Python blocks, every command line, the CLI reference.

A Python block is runnable when the line just before its fence is RUNNABLE; the runnable blocks of one page run
top to bottom as one script. Every `dpsac ...` line of a shell block, in any page or the README, must parse.
"""

from __future__ import annotations

import os
import re
import shlex
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest

from dpsac.cli import build_parser

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
README = ROOT / "README.md"
PAGES = [README, *sorted(DOCS.rglob("*.md"))]
RUNNABLE = "<!-- runnable -->"
SHELL = ("", "bash", "sh", "shell")  # the info strings of shell blocks
# the examples train for 50,000 steps; the test trains 1,100 of them (1,000 warm-up steps, then 100 updates)
STEPS_AS_WRITTEN, STEPS_IN_TEST = "total_steps=50_000", "total_steps=1_100"


def name(page: Path) -> str:
    return page.relative_to(ROOT).as_posix()


def fenced_blocks(text: str) -> list[tuple[str, str, bool]]:
    """The fenced blocks of ``text`` as (info string, code, runnable: RUNNABLE is the line before the fence)."""
    blocks: list[tuple[str, str, bool]] = []
    current: list[str] | None = None
    info, runnable, previous = "", False, ""
    for line in text.splitlines():
        if current is None and line.startswith("```"):
            current, info, runnable = [], line[3:].strip(), previous.strip() == RUNNABLE
        elif current is not None and line.strip() == "```":
            blocks.append((info, "\n".join(current) + "\n", runnable))
            current = None
        elif current is not None:
            current.append(line)
        previous = line
    return blocks


def runnable_script(page: Path) -> str:
    return "\n".join(code for info, code, runnable in fenced_blocks(page.read_text()) if runnable)


RUNNABLE_PAGES = [p for p in PAGES if runnable_script(p)]


def test_runnable_marks_python_blocks() -> None:
    """A mark that is not followed by a Python block would silently run nothing: each one must be."""
    for page in PAGES:
        text = page.read_text()
        marks = sum(line.strip() == RUNNABLE for line in text.splitlines())
        python = [info for info, _, runnable in fenced_blocks(text) if runnable]
        assert python == ["python"] * marks, f"{name(page)}: each {RUNNABLE} must stand just before a ```python fence"
    assert "docs/using.md" in map(name, RUNNABLE_PAGES), "the Python API example is no longer marked runnable"


def check_using(cwd: Path, stdout: str) -> None:
    """A new user's session: train, load the policy, run an episode, export to ONNX and run that."""
    lines = stdout.splitlines()
    assert lines[0].startswith("step 1100: return ")  # the callback saw the final evaluation
    assert re.fullmatch(r"runs/Hopper-v5/dpsac/seed_0: return -?\d+\.\d", lines[-1]), lines[-1]
    assert sorted(p.name for p in cwd.iterdir()) == ["hopper.json", "hopper.onnx", "runs"]  # nothing else left


# what each runnable page's script must print and leave behind, beyond exiting with 0
CHECKS: dict[str, Callable[[Path, str], None]] = {"docs/using.md": check_using}
# the number of runnable blocks of each page, so that a block that loses its mark is noticed
BLOCKS = {"docs/using.md": 2}


@pytest.mark.slow  # about 20 s a page that trains: a real (short) training, its compile included
@pytest.mark.parametrize("page", RUNNABLE_PAGES, ids=name)
def test_runnable_blocks_run_as_written(page: Path, tmp_path: Path) -> None:
    """The page's runnable blocks as one script, in a clean cwd, with its training shortened."""
    blocks = [code for info, code, runnable in fenced_blocks(page.read_text()) if runnable]
    assert len(blocks) == BLOCKS.get(name(page), len(blocks)), f"{name(page)}'s runnable blocks changed: update BLOCKS"
    script = "\n".join(blocks)
    # any training in a page's example is the one length this test knows how to shorten
    assert script.count("total_steps=") == script.count(STEPS_AS_WRITTEN), "a new training length: update this test"
    if name(page) == "docs/using.md":
        assert script.count(STEPS_AS_WRITTEN) == 1, "the example's training length changed: update this test"
    cwd = tmp_path / "user"
    cwd.mkdir()
    proc = subprocess.run(
        [sys.executable, "-c", script.replace(STEPS_AS_WRITTEN, STEPS_IN_TEST)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=600,
        env={**os.environ, "JAX_PLATFORMS": "cpu"},
    )
    assert proc.returncode == 0, proc.stderr[-3000:]
    if name(page) in CHECKS:
        CHECKS[name(page)](cwd, proc.stdout)


def page_commands() -> list[tuple[str, list[str]]]:
    """Every `dpsac ...` command of the shell blocks of every page, as (page, argv): comments dropped,
    continued lines joined."""
    commands = []
    for page in PAGES:
        for info, code, _ in fenced_blocks(page.read_text()):
            if info not in SHELL:
                continue
            for line in code.replace("\\\n", " ").splitlines():
                if line.split()[:1] == ["dpsac"]:
                    commands.append((name(page), shlex.split(line, comments=True)[1:]))
    return commands


COMMANDS = page_commands()


def test_the_pages_show_every_subcommand() -> None:
    """The command lines below come from the pages: if the parsing of the pages broke, this would find few."""
    shown = {argv[0] for _, argv in COMMANDS}
    assert {"train", "eval", "export", "sweep", "report", "bench", "reproduce"} <= shown, shown
    assert "README.md" in {page for page, _ in COMMANDS}


@pytest.mark.parametrize("page, argv", COMMANDS, ids=[f"{p}: {' '.join(a)}" for p, a in COMMANDS])
def test_command_lines_parse(page: str, argv: list[str]) -> None:
    build_parser().parse_args(argv)  # an unknown subcommand or flag exits with status 2


def test_cli_reference_is_up_to_date() -> None:
    proc = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "cli_reference.py"), "--check"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr


def test_docs_name_each_ambiguity_and_its_option() -> None:
    text = (ROOT / "docs" / "ambiguities.md").read_text()
    for label in ("A1", "A2", "A3", "A4", "A5", "A6", "A7"):
        assert f"## {label}:" in text, label
    for flag in ("--select", "--select-scope", "--alpha-per-policy", "--eval-policy", "--batch-size", "--env"):
        assert f"`{flag}" in text, flag


# a reader has the repository only: no page, source file or script names a path of the machine it was written on
OUTSIDE = re.compile(r"\.\./shared\b|(?<![\w~])/(?:root|home|work)/")


def test_no_page_or_source_names_a_path_outside_the_repository() -> None:
    sources = [p for d in ("src", "scripts", "benchmarks", "experiments", "tests") for p in (ROOT / d).rglob("*")]
    files = [*PAGES, *(p for p in sources if p.suffix in (".py", ".sh", ".md") and p.name != "test_docs.py")]
    lines = ((p, n, ln) for p in files for n, ln in enumerate(p.read_text().splitlines(), 1))
    found = [f"{name(p)}:{n}" for p, n, ln in lines if OUTSIDE.search(ln)]
    assert not found, found
