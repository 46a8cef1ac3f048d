"""A pre-registered study's plan file (TOML, read with the standard library): what runs, how it is scored and
judged, and the rules while it runs. Every value is checked here, so that a plan that would fail later is one
line now, naming the key, the bad value and what is allowed."""

from __future__ import annotations

import tomllib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, get_args

from dpsac.agents import names, resolve
from dpsac.config import IMPLS, LABEL_PATTERN, Config, ConfigError

ScoreKind = Literal["window", "at-budget", "max", "at"]
Diverged = Literal["score-what-it-reached"]
LostCheckpoint = Literal["start-again"]
Normalise = Literal["d4rl", "none"]
# keys a label may not set: the plan's grid sets them
GRID_KEYS = ("env", "seed", "total_steps", "out", "label", "threads")


@dataclass(frozen=True)
class Score:
    """How a seed is scored: its mean evaluation over the last ``steps`` before the budget (window), its evaluation
    at the budget, its largest evaluation over the run (the paper's Table 2), or its evaluation at ``steps``."""

    kind: ScoreKind
    steps: int | None = None

    def describe(self, budget: int) -> str:
        if self.kind == "window":
            return f"each seed's mean evaluation return over ({budget - (self.steps or 0):,}, {budget:,}]"
        if self.kind == "at-budget":
            return f"each seed's evaluation return at {budget:,} steps"
        if self.kind == "max":
            return "each seed's largest evaluation return over its whole run (each the mean of its episodes)"
        return f"each seed's evaluation return at {self.steps:,} steps"


@dataclass(frozen=True)
class StudyPlan:
    """A study: its question, its runs (tasks x labels x seeds at one budget, from one commit) and its analysis."""

    path: Path
    question: str
    tasks: tuple[str, ...]
    labels: dict[str, dict[str, Any]]  # label -> its dpsac train options (Config fields)
    seeds: tuple[int, ...]
    budget: int
    settings: dict[str, Any]  # options every run takes
    commit: str | None
    records: Path  # where the finished runs' records are committed, relative to the repository
    root: str  # the clone, its environment, the runs and the cache, outside the work tree
    workers: int
    variant: str
    baseline: str
    primary: Score
    secondary: tuple[Score, ...]
    story: tuple[int, ...]
    level: float
    bootstrap_reps: int
    bootstrap_seed: int
    permutations: int
    normalise: Normalise
    diverged: Diverged
    lost_checkpoint: LostCheckpoint

    @property
    def runs(self) -> int:
        return len(self.tasks) * len(self.labels) * len(self.seeds)

    def configs(self) -> list[Config]:
        """Every run's resolved configuration, seed by seed (every task and label of a seed, then the next), so
        that a study stopped early holds every label at the same seeds."""
        out = []
        for seed in self.seeds:
            for env in self.tasks:
                for label, options in self.labels.items():
                    values = {**self.settings, **options, "env": env, "seed": seed, "label": label}
                    try:
                        out.append(resolve(Config(**values, total_steps=self.budget, threads=1, out=self.root)))
                    except ConfigError as e:
                        raise ConfigError(f"labels.{label}: {e}") from None
        return out


def _bad(key: str, value: object, allowed: str) -> ConfigError:
    return ConfigError(f"{key}={value!r} is invalid: must be {allowed}")


def _table(data: Mapping[str, Any], key: str, required: bool = True) -> dict[str, Any]:
    value = data.get(key, None if required else {})
    if not isinstance(value, dict):
        raise _bad(key, value, "a table ([" + key + "])")
    return value


def _int(table: Mapping[str, Any], key: str, where: str, default: int | None = None, low: int = 1) -> int:
    value = table.get(key, default)
    if type(value) is not int or value < low:
        raise _bad(f"{where}.{key}", value, f"an integer >= {low}")
    return value


def _choice(table: Mapping[str, Any], key: str, where: str, literal: Any, default: str) -> Any:
    value = table.get(key, default)
    allowed = get_args(literal)
    if value not in allowed:
        raise _bad(f"{where}.{key}", value, "one of " + ", ".join(allowed))
    return value


def _unknown(table: Mapping[str, Any], where: str, known: Sequence[str]) -> None:
    extra = sorted(set(table) - set(known))
    if extra:
        raise ConfigError(f"{where} has unknown keys {extra}; allowed: {', '.join(known)}")


def _score(value: object, where: str, budget: int) -> Score:
    if not isinstance(value, dict):
        raise _bad(where, value, 'a table such as { kind = "window", steps = 25000 }')
    _unknown(value, where, ("kind", "steps"))
    kind = _choice(value, "kind", where, ScoreKind, "")
    steps = value.get("steps")
    if kind in ("window", "at"):
        if type(steps) is not int or not 0 < steps <= budget:
            raise _bad(f"{where}.steps", steps, f"an integer in (0, {budget}] for kind {kind!r}")
    elif steps is not None:
        raise ConfigError(f"{where}.steps is for kind 'window' or 'at', not {kind!r}")
    return Score(kind, steps)


def _options(label: str, options: object, where: str) -> dict[str, Any]:
    """A label's (or every run's) train options, each a Config field of the right type."""
    from dpsac.sweep.grid import check_key, parse_value

    if not isinstance(options, dict):
        raise _bad(where, options, 'a table of dpsac train options, such as { algo = "sac" }')
    out = {}
    for key, value in options.items():
        if key in GRID_KEYS:
            raise ConfigError(f"{where}.{key} is set by the plan itself (its tasks, seeds and budget), not a label")
        try:
            if key in ("algo", "impl"):  # the sweep's axes, which a label names here
                allowed = names() if key == "algo" else IMPLS
                if value not in allowed:
                    raise _bad(key, value, "one of " + ", ".join(allowed))
                out[key] = value
                continue
            check_key(key)
            out[key] = parse_value(key, ",".join(map(str, value)) if isinstance(value, list) else str(value))
        except ConfigError as e:
            raise ConfigError(f"{where}: {e}") from None
    return out


def load_plan(path: Path) -> StudyPlan:
    """The plan in ``path``, every value checked; ConfigError naming the first bad one."""
    try:
        data = tomllib.loads(path.read_bytes().decode())
    except FileNotFoundError:
        raise ConfigError(f"plan={str(path)!r} is invalid: no such file") from None
    except (OSError, UnicodeDecodeError, tomllib.TOMLDecodeError) as e:
        raise ConfigError(f"plan {str(path)!r} is not a readable TOML file ({e})") from None
    _unknown(data, "the plan", ("study", "grid", "labels", "compare", "scores", "statistics", "rules"))
    study, grid, labels = _table(data, "study"), _table(data, "grid"), _table(data, "labels")
    compare, scores = _table(data, "compare"), _table(data, "scores")
    stats, rules = _table(data, "statistics", False), _table(data, "rules", False)
    _unknown(study, "[study]", ("question", "commit", "records", "root", "workers"))
    _unknown(grid, "[grid]", ("tasks", "seeds", "budget", "settings"))
    _unknown(compare, "[compare]", ("variant", "baseline"))
    _unknown(scores, "[scores]", ("primary", "secondary", "story"))
    _unknown(stats, "[statistics]", ("level", "bootstrap_reps", "bootstrap_seed", "permutations", "normalise"))
    _unknown(rules, "[rules]", ("diverged", "lost_checkpoint"))
    question = study.get("question")
    if not (isinstance(question, str) and question.strip()):
        raise _bad("study.question", question, "the question in one sentence")
    commit = study.get("commit")
    if commit is not None and not (
        isinstance(commit, str) and len(commit) == 40 and set(commit) <= set("0123456789abcdef")
    ):
        raise _bad("study.commit", commit, "a full 40-digit commit hash (or left out: the current commit)")
    for key in ("records", "root"):
        if not (isinstance(study.get(key), str) and study[key].strip()):
            raise _bad(f"study.{key}", study.get(key), "a directory path")
    tasks, seeds = grid.get("tasks"), grid.get("seeds")
    if not (isinstance(tasks, list) and tasks and all(isinstance(t, str) and t for t in tasks)):
        raise _bad("grid.tasks", tasks, "a list of Gymnasium ids")
    if any(":" in t for t in tasks):
        raise ConfigError("grid.tasks names a 'module:Name' task; a plan file imports nothing: register it first")
    if not (isinstance(seeds, list) and seeds and all(type(s) is int and 0 <= s < 2**31 for s in seeds)):
        raise _bad("grid.seeds", seeds, "a list of integers in [0, 2^31)")
    for name, values in (("grid.tasks", tasks), ("grid.seeds", seeds)):
        if len(set(values)) != len(values):
            raise ConfigError(f"{name} repeats a value: give each once")
    budget = _int(grid, "budget", "grid")
    settings = _options("", grid.get("settings", {}), "grid.settings")
    if not labels:
        raise ConfigError("[labels] is empty: give two or more, each a table of dpsac train options")
    for label in labels:
        if LABEL_PATTERN.fullmatch(label) is None:
            raise _bad("label", label, "letters, digits, '.', '_' or '-', starting with a letter or digit")
    parsed = {label: _options(label, options, f"labels.{label}") for label, options in labels.items()}
    variant, baseline = str(compare.get("variant")), str(compare.get("baseline"))
    for key in ("variant", "baseline"):
        if compare.get(key) not in parsed:
            raise _bad(f"compare.{key}", compare.get(key), "one of the labels (" + ", ".join(parsed) + ")")
    if variant == baseline:
        raise ConfigError(f"compare.variant and compare.baseline are both {variant!r}: compare two labels")
    secondary = scores.get("secondary", [])
    story = scores.get("story", [])
    if not isinstance(secondary, list):
        raise _bad("scores.secondary", secondary, "a list of score tables")
    if not (isinstance(story, list) and all(type(s) is int and 0 < s <= budget for s in story)):
        raise _bad("scores.story", story, f"a list of steps in (0, {budget}]")
    level = stats.get("level", 0.95)
    if not (isinstance(level, float) and 0.5 < level < 1):
        raise _bad("statistics.level", level, "a number in (0.5, 1), such as 0.95")
    plan = StudyPlan(
        path=path,
        question=question.strip(),
        tasks=tuple(tasks),
        labels=parsed,
        seeds=tuple(seeds),
        budget=budget,
        settings=settings,
        commit=commit,
        records=Path(study["records"]),
        root=study["root"],
        workers=_int(study, "workers", "study", 2),
        variant=variant,
        baseline=baseline,
        primary=_score(scores.get("primary"), "scores.primary", budget),
        secondary=tuple(_score(s, f"scores.secondary[{i}]", budget) for i, s in enumerate(secondary)),
        story=tuple(story),
        level=level,
        bootstrap_reps=_int(stats, "bootstrap_reps", "statistics", 2000, low=100),
        bootstrap_seed=_int(stats, "bootstrap_seed", "statistics", 0, low=0),
        permutations=_int(stats, "permutations", "statistics", 20000, low=100),
        normalise=_choice(stats, "normalise", "statistics", Normalise, "d4rl"),
        diverged=_choice(rules, "diverged", "rules", Diverged, "score-what-it-reached"),
        lost_checkpoint=_choice(rules, "lost_checkpoint", "rules", LostCheckpoint, "start-again"),
    )
    plan.configs()  # every run's values, checked as `dpsac train` checks them
    for env_id in plan.tasks:  # an unknown or discrete task, as `dpsac sweep` refuses it, before any run
        from dpsac.envs import make_env

        try:
            make_env(env_id)[0].close()
        except ConfigError as e:
            raise ConfigError(f"grid.tasks: {e}") from None
    return plan
