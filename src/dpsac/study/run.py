"""`dpsac study run`: every planned run, trained from a clone of the plan's commit with its own environment outside
the work tree, by the sweep of that clone (restartable: rerun to go on), each finished run's records committed
under the plan's records folder as it finishes, and every start and stop in the plan's log.

It refuses to start unless the plan file and its page are committed and unchanged, and once a study has started
its plan may not change: started.json beside the plan, committed with the records, holds what the first run
started from.
"""

from __future__ import annotations

import contextlib
import datetime
import hashlib
import json
import os
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dpsac import runs
from dpsac.config import Config, ConfigError
from dpsac.runs.provenance import cpu_fields
from dpsac.study.plan import StudyPlan
from dpsac.study.records import (
    committed,
    diverged_dir,
    diverged_runs,
    keep_diverged,
    keep_runs,
    put_back,
    state,
)
from dpsac.sweep.records import read_status, run_lock

RECORDS_EVERY_S = 300.0  # how often finished runs' records are committed while the sweep trains
LOG_HEAD = (
    "# The study's log\n\nEvery start and stop of its runs, as `dpsac study run` wrote them.\n\n"
    "| when (UTC) | what |\n|---|---|\n"
)


def git(repo: Path, *args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["git", "-C", str(repo), *args], capture_output=True, text=True, timeout=120)


def page_of(plan: StudyPlan) -> Path:
    """The plan's page, written by `dpsac study plan` beside the plan file."""
    return plan.path.with_name("plan.md")


def log_of(plan: StudyPlan) -> Path:
    return plan.path.with_name("log.md")


def check_committed(repo: Path, paths: Sequence[Path]) -> None:
    """ConfigError unless every path is tracked by git and unchanged since its last commit."""
    for path in paths:
        rel = path.resolve().relative_to(repo.resolve()).as_posix()
        if not path.exists():
            raise ConfigError(f"{rel!r} does not exist: write the plan's page with `dpsac study plan` and commit it")
        if git(repo, "ls-files", "--error-unmatch", rel).returncode != 0:
            raise ConfigError(f"{rel!r} is not committed: commit the plan file and its page before the first run")
        if git(repo, "status", "--porcelain", "--", rel).stdout.strip():
            raise ConfigError(
                f"{rel!r} differs from its commit: a plan is fixed before its runs; restore it (git restore {rel}) "
                "or, before any run has started, commit it"
            )


def code_commit(plan: StudyPlan, repo: Path) -> str:
    """The code the runs train with: the plan's commit, else the commit that last changed the plan file or page."""
    if plan.commit:
        return plan.commit
    rels = [p.resolve().relative_to(repo.resolve()).as_posix() for p in (plan.path, page_of(plan))]
    out = git(repo, "log", "-1", "--format=%H", "--", *rels).stdout.strip()
    if not out:
        raise ConfigError(f"{rels[0]!r} has no commit: commit the plan file and its page before the first run")
    return out


def _sha256(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def started_of(plan: StudyPlan) -> Path:
    """Where what the study's first run started from is kept: beside the plan, committed with the records, so
    that a new machine knows it too."""
    return plan.path.with_name("started.json")


def first_run(root: Path, plan: StudyPlan, commit: str, write: bool = True) -> dict[str, Any]:
    """What the study's first run started from (started.json beside the plan, written then unless ``write`` is
    False; a root's study.json, where an earlier version kept it, is taken over); ConfigError where the plan, its
    page or its commit has changed since."""
    now = {"plan_sha256": _sha256(plan.path), "page_sha256": _sha256(page_of(plan)), "commit": commit}
    path = started_of(plan)
    if not path.exists() and (root / "study.json").exists():
        path = root / "study.json"
    if not path.exists():
        record = {**now, "plan": plan.path.name, "started": _utc()}
        if write:
            runs.atomic_write_json(started_of(plan), record)
        return record
    try:
        record = json.loads(path.read_text())
        old = {k: record[k] for k in now}
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise ConfigError(
            f"{str(path)!r} is damaged ({type(e).__name__}): it says what the study started from"
        ) from None
    for key, what in (("plan_sha256", "plan file"), ("page_sha256", "plan page"), ("commit", "code commit")):
        if old[key] != now[key]:
            raise ConfigError(
                f"the {what} changed since the study's first run ({record.get('started', '?')}; {path}): a changed "
                "plan is a new study, with a root and records of its own"
            )
    if write and path != started_of(plan):
        runs.atomic_write_json(started_of(plan), record)
    return record


def _utc() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M")


def clone(repo: Path, code: Path, commit: str) -> None:
    """``code``: a clone of ``repo`` at ``commit`` (made once; never moved once the study has started)."""
    if not (code / ".git").exists():
        if code.exists() and any(code.iterdir()):
            raise ConfigError(f"{str(code)!r} exists and is not a clone: give the study a root of its own")
        made = git(repo, "clone", "-q", "--no-checkout", str(repo.resolve()), str(code))
        if made.returncode != 0:
            raise ConfigError(f"could not clone {str(repo)!r} into {str(code)!r}: {made.stderr.strip()}")
        if git(code, "checkout", "-q", commit).returncode != 0:
            shutil.rmtree(code)
            raise ConfigError(f"commit {commit} is not in {str(repo)!r}: the plan's commit must be in its repository")
    head = git(code, "rev-parse", "HEAD").stdout.strip()
    if head != commit:
        raise ConfigError(f"{str(code)!r} is at {head or 'no commit'}, not the plan's commit {commit}")


def environment(code: Path, python: Path | None, log: Path) -> tuple[str, dict[str, str]]:
    """The interpreter the runs train with and what its environment adds: the clone's own locked environment
    (made by its scripts/setup.sh), or ``python``'s with the clone's source first on its path."""
    if python is not None:
        return str(python), {"PYTHONPATH": str(code / "src")}
    exe = code / ".venv" / "bin" / "python"
    if not (code / ".venv" / "bin" / "dpsac").exists():
        setup = code / "scripts" / "setup.sh"
        if not setup.exists():
            raise ConfigError(f"{str(code)!r} has no scripts/setup.sh: give --python, an environment with its packages")
        with log.open("ab") as out:
            made = subprocess.run(["bash", str(setup)], cwd=code, stdout=out, stderr=subprocess.STDOUT)
        if made.returncode != 0:
            raise ConfigError(f"the clone's environment could not be made (exit {made.returncode}): see {log}")
    return str(exe), {}


def _value(value: object) -> str:
    if isinstance(value, tuple | list):
        return ",".join(map(str, value))
    if isinstance(value, bool):
        return str(value).lower()
    return "none" if value is None else str(value)


def sweep_args(plan: StudyPlan) -> list[str]:
    """The plan's grid as `dpsac sweep` options: --algos alone where each label is an algorithm under its own name
    (as sweeps of every version read them), else a variant for each label, naming its algorithm."""
    default = plan.settings.get("algo", Config.algo)
    algo = {label: opts.get("algo", default) for label, opts in plan.labels.items()}
    for label, opts in plan.labels.items():
        if opts.get("impl", plan.settings.get("impl", "dpsac")) != "dpsac":
            raise ConfigError(f"labels.{label}.impl: dpsac study run trains dpsac's own; compare SB3 with dpsac sweep")
    algos = list(dict.fromkeys(algo.values()))
    settings = {k: v for k, v in plan.settings.items() if k not in ("algo", "impl")}
    args = ["--algos", *algos, "--envs", *plan.tasks, "--seeds", *map(str, plan.seeds)]
    if any(label != algo[label] or set(opts) - {"algo", "impl"} for label, opts in plan.labels.items()):
        args.append("--variants")
        for label, opts in plan.labels.items():
            rest = {k: v for k, v in opts.items() if k not in ("algo", "impl")}
            args.append(",".join([f"{label}=algo={algo[label]}", *(f"{k}={_value(v)}" for k, v in rest.items())]))
    for key, value in {**settings, "total_steps": plan.budget}.items():
        args += ["--set", f"{key}={_value(value)}"]
    return args


@dataclass
class Study:
    """One `dpsac study run`: where its pieces are, and the keeper that commits records and log lines."""

    plan: StudyPlan
    repo: Path
    root: Path
    say: Callable[[str], None]

    def __post_init__(self) -> None:
        self.repo = self.repo.resolve()  # the plan's paths are as the user gave them, from wherever they are
        self.runs = self.root / "runs"
        self.records = self.repo / self.plan.records
        self.diverged = diverged_dir(self.records)
        self.log = log_of(self.plan).resolve()
        self.started = started_of(self.plan).resolve()
        self._lock = threading.Lock()

    def names(self) -> list[str]:
        return [runs.run_dir_for(".", cfg).as_posix() for cfg in self.plan.configs()]

    def done(self) -> int:
        """How many planned runs have their finished records committed (a damaged one counts as not yet)."""
        return sum(_committed(self.records, n) for n in self.names())

    def where(self) -> str:
        """Each unfinished run that has started, with its step, in a few words."""
        started = []
        for name in self.names():
            st = read_status(self.runs / name)
            if st.get("state") not in (None, "done", "diverged"):
                started.append(f"{name} at step {int(st.get('step') or 0):,}")
        return "; ".join(started) or "no run under way"

    def note(self, text: str) -> None:
        """One row of the plan's log, committed with the records on the next keep."""
        with self._lock:
            head = "" if self.log.exists() else LOG_HEAD
            old = self.log.read_text() if self.log.exists() else ""
            runs.atomic_write_bytes(self.log, (head + old + f"| {_utc()} | {text} |\n").encode())
        self.say(text)

    def keep(self) -> None:
        """Copies the finished and diverged runs' records and commits them with the log."""
        with self._lock:
            if self.runs.is_dir():
                keep_runs(self.runs, self.records)
                keep_diverged(self.runs, self.diverged)
            paths = [p for p in (self.records, self.diverged, self.log, self.started) if p.exists()]
            rels = [p.relative_to(self.repo).as_posix() for p in paths]
            if not rels or not git(self.repo, "status", "--porcelain", "--", *rels).stdout.strip():
                return
            git(self.repo, "add", "--", *rels)
            n = self.done()
            made = git(
                self.repo,
                "commit",
                "-q",
                "-m",
                f"records: {self.plan.records.parent.as_posix()}, the finished runs so far ({n} of {self.plan.runs})",
                "--",
                *rels,
            )
            if made.returncode != 0:
                self.say(f"could not commit the records now ({made.stderr.strip()[:200]}); the next pass will")

    @contextlib.contextmanager
    def keeping(self, every: float) -> Iterator[None]:
        """Keeps the records every ``every`` seconds while the block runs, and once at its end."""
        stop = threading.Event()

        def loop() -> None:
            while not stop.wait(every):
                try:
                    self.keep()
                except Exception as e:  # a record being written: the next pass, or the last keep, takes it
                    self.say(f"records not kept this pass ({type(e).__name__}: {e})")

        keeper = threading.Thread(target=loop, daemon=True)
        keeper.start()
        try:
            yield
        finally:
            stop.set()
            keeper.join()
            self.keep()

    def set_aside(self, isa: str) -> None:
        """Unfinished runs trained on another kind of CPU start again from step 0 (a checkpoint cannot follow)."""
        mark = self.root / "cpu_isa"
        was = _recorded_cpu_kind(mark)
        if was is not None and was != isa:
            aside = self.root / "set-aside" / datetime.datetime.now(datetime.UTC).strftime("%Y%m%dT%H%M%SZ")
            for run in sorted(self.runs.glob("*/*/seed_*")):
                if state(run) not in ("done", "diverged"):
                    name = run.relative_to(self.runs).as_posix()
                    (aside / name).parent.mkdir(parents=True, exist_ok=True)
                    run.rename(aside / name)
                    self.note(f"{name} trained on another CPU kind ({was}); set aside in {aside}, from step 0 again")
        runs.atomic_write_bytes(mark, (isa + "\n").encode())


def _recorded_cpu_kind(mark: Path) -> str | None:
    """The CPU kind the root's runs trained on, as its ``cpu_isa`` file says (None: none yet); ConfigError for a
    damaged one, which must not set the runs aside."""
    if not mark.exists():
        return None
    try:
        text = mark.read_bytes().decode("utf-8").strip()
    except (OSError, UnicodeDecodeError) as e:
        text, why = "", str(e)
    else:
        why = "it is not a list of CPU features"
    if not text or not all(c.isalnum() or c in "_ " for c in text):
        raise ConfigError(
            f"{mark} is damaged ({why}): it names the CPU kind the study's runs trained on; write that kind back "
            "(the runs' config.json give it under hardware.cpu_isa) or move the file aside to take this machine's"
        )
    return text


def run(
    plan: StudyPlan,
    repo: Path,
    backend: Sequence[str] = (),
    python: Path | None = None,
    dry_run: bool = False,
    say: Callable[[str], None] = print,
) -> int:
    """Trains the plan's runs not yet done; the sweep's exit status (0: every run done or diverged). ``dry_run``:
    the same checks, then the sweep's own dry run from the clone: what each run would do, nothing trained,
    written or committed beyond the clone and its environment."""
    page = page_of(plan)
    check_committed(repo, [plan.path, page])
    commit = code_commit(plan, repo)
    root = Path(plan.root).expanduser()
    if root.resolve().is_relative_to(repo.resolve()):
        raise ConfigError(f"study.root={plan.root!r} is inside the work tree: a study trains outside it")
    root.mkdir(parents=True, exist_ok=True)
    first_run(root, plan, commit, write=not dry_run)
    study = Study(plan, repo, root, lambda s: say(f"[dpsac study] {s}"))
    clone(repo, root / "code", commit)
    exe, extra = environment(root / "code", python, root / "setup.log")
    env = {**os.environ, **extra, "DPSAC_CACHE_DIR": str(root / "cache")}
    env.setdefault("JAX_PLATFORMS", "cpu")
    cmd = [exe, "-m", "dpsac.cli", "sweep", *sweep_args(plan), "--workers", str(plan.workers), "--cpus-per-run", "1"]
    cmd += [*backend, "--out", str(study.runs)]
    if dry_run:
        say("[dpsac study] " + " ".join(cmd[1:]))
        return subprocess.run([*cmd, "--dry-run"], env=env).returncode
    local = not backend or backend[:2] == ["--backend", "local"]
    isa = _cpu_kind(exe, env)
    if local:
        study.set_aside(isa)
    study.runs.mkdir(parents=True, exist_ok=True)
    for kept in (study.records, study.diverged):
        for name in put_back(kept, study.runs):
            study.say(f"{name} put back from its committed records")
    with contextlib.ExitStack() as held:
        for name in diverged_runs(study.runs):  # the sweep would train a diverged run again: each is held locked
            if not held.enter_context(run_lock(study.runs / "_sweep", name)):
                raise ConfigError(f"{name} is locked by another process: is this study running elsewhere?")
        where = f"on {cpu_fields().get('model name', 'this machine')} ({isa})" if local else f"with {' '.join(backend)}"
        study.note(
            f"`dpsac study run` starts at commit `{commit[:7]}` {where}, {plan.workers} runs at a time: "
            f"{study.done()} of {plan.runs} runs done; {study.where()}"
        )
        with study.keeping(RECORDS_EVERY_S):
            rc = _sweep(cmd, env, root / "sweep.log")
        why = {0: "the sweep ended", -signal.SIGTERM: "stopped by SIGTERM", -signal.SIGINT: "stopped by SIGINT"}
        study.note(
            f"`dpsac study run` stops ({why.get(rc, f'the sweep exited {rc}')}): {study.done()} of {plan.runs} runs "
            f"done; {study.where()}"
        )
    study.keep()
    return 0 if rc == 0 else (128 - rc if rc < 0 else rc)


def _committed(records: Path, name: str) -> bool:
    try:
        return committed(records, name)
    except ConfigError:  # a record being written, or damaged: the report, which judges it, says which
        return False


def _cpu_kind(exe: str, env: dict[str, str]) -> str:
    """The instruction sets a run's digits follow, as the clone's own code names them (the words a study root's
    cpu_isa holds must not change with the version that reads them)."""
    code = "from dpsac.runs import hardware; print(' '.join(hardware()['cpu_isa']))"  # as older commits have it too
    got = subprocess.run([exe, "-c", code], env=env, capture_output=True, text=True, timeout=300)
    if got.returncode != 0 or not got.stdout.strip():
        raise ConfigError(f"the clone's environment cannot say its CPU kind: {got.stderr.strip()[-300:]}")
    return got.stdout.strip().splitlines()[-1]


def _sweep(cmd: list[str], env: dict[str, str], log: Path) -> int:
    """Runs the sweep, its output to ``log`` and the terminal; SIGTERM and SIGINT reach it and end it cleanly.
    Returns its exit status, or minus the signal that stopped this command."""
    got: list[int] = []

    def forward(signum: int, frame: Any) -> None:
        got.append(signum)
        with contextlib.suppress(ProcessLookupError):
            child.send_signal(signum)

    with log.open("ab") as out:
        child = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, start_new_session=True)
        old = {s: signal.signal(s, forward) for s in (signal.SIGTERM, signal.SIGINT)}
        try:
            assert child.stdout is not None
            for line in child.stdout:
                out.write(line)
                out.flush()
                sys.stdout.buffer.write(line)
                sys.stdout.flush()
            rc = child.wait()
        finally:
            for s, h in old.items():
                signal.signal(s, h)
    return -got[0] if got else rc
