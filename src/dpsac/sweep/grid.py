"""The grid: algorithms x tasks x seeds (x variants x implementations), presets, and typed --set overrides."""

from __future__ import annotations

import dataclasses
import itertools
import json
import os
import re
import types
import typing
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, get_args, get_origin

from dpsac import runs
from dpsac.config import IMPLS, LABEL_PATTERN, Config, ConfigError
from dpsac.envs import make_env

SWEEP_DIR = "_sweep"  # the sweep's own records, beside its runs under out

# The grid of the paper's section 6; its settings are Table 1's, which are Config's defaults.
PRESETS: dict[str, dict[str, tuple[Any, ...]]] = {
    "paper": {
        "algos": ("dpsac", "sac", "td3"),
        "envs": ("Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"),
        "seeds": (0, 1, 2, 3, 4),
    }
}
# Keys a --set or a variant may not change: the grid sets them (and --cpus-per-run sets the threads).
GRID_KEYS: dict[str, str] = {
    "algo": "--algos",
    "env": "--envs",
    "seed": "--seeds",
    "out": "--out",
    "label": "--variants",
    "impl": "--impls",
    "threads": "--cpus-per-run",
}
_TRUE, _FALSE = {"true", "1", "yes", "on"}, {"false", "0", "no", "off"}


# --- overrides: `key=value` text checked against Config's field types


def _config_fields() -> dict[str, Any]:
    hints = typing.get_type_hints(Config)
    return {f.name: hints[f.name] for f in dataclasses.fields(Config)}


def check_key(key: str) -> None:
    """A key an override may set: a Config field the grid does not set."""
    fields = _config_fields()
    if key not in fields:
        allowed = ", ".join(k for k in fields if k not in GRID_KEYS)
        raise ConfigError(f"unknown configuration key {key!r}; allowed: {allowed}")
    if key in GRID_KEYS:
        raise ConfigError(f"{key} is set by the sweep's {GRID_KEYS[key]}, not by an override")


def parse_value(key: str, text: str) -> Any:
    """``text`` as a value of Config field ``key``; ConfigError naming the key, the value and what is allowed."""
    check_key(key)
    tp = _config_fields()[key]
    if get_origin(tp) in (typing.Union, types.UnionType):
        if text.strip().lower() in ("none", "null"):
            return None  # the "resolved per task or algorithm" default
        tp = next(a for a in get_args(tp) if a is not type(None))
    bad = f"{key}={text!r} is invalid: must be "
    if get_origin(tp) is Literal:
        if text not in get_args(tp):
            raise ConfigError(bad + "one of " + ", ".join(get_args(tp)))
        return text
    if tp is bool:
        if text.lower() not in _TRUE | _FALSE:
            raise ConfigError(bad + "true or false")
        return text.lower() in _TRUE
    if get_origin(tp) is tuple:
        # widths as "64,64" or "64 64": a comma inside --variants' lists is read the same way
        parts = [p for p in re.split(r"[,\s]+", text.strip()) if p]
        if not parts or not all(re.fullmatch(r"[+-]?\d+", p) for p in parts):
            raise ConfigError(bad + "integers separated by commas or spaces")
        return tuple(int(p) for p in parts)
    if tp is int:
        if not re.fullmatch(r"[+-]?\d+", text.strip().replace("_", "")):
            raise ConfigError(bad + "an integer")
        return int(text.strip().replace("_", ""))
    if tp is float:
        try:
            return float(text)
        except ValueError:
            raise ConfigError(bad + "a number") from None
    return text


def parse_assignment(item: str) -> tuple[str, Any]:
    key, sep, text = item.partition("=")
    key = key.strip().replace("-", "_")
    if not sep or not key:
        raise ConfigError(f"override {item!r} is invalid: must be key=value, e.g. select=max-logp")
    return key, parse_value(key, text)


def parse_overrides(items: Sequence[str]) -> dict[str, Any]:
    """``--set key=value`` items as typed Config values; a key given twice keeps the last value."""
    return dict(parse_assignment(item) for item in items)


@dataclass(frozen=True)
class Variant:
    """One arm of an ablation: its name becomes the runs' label (their directory's algo part)."""

    name: str
    overrides: Mapping[str, Any] = field(default_factory=dict)
    algo: str | None = None  # a variant naming its algorithm is an arm of that one alone, labelled by its name


def parse_variant(text: str) -> Variant:
    """``name=key=value,key=value`` (or a bare ``name``, the unchanged configuration under that label).

    A comma starts a new assignment only where ``key=`` follows it, so ``hidden=64,64`` stays one value.
    ``algo=X`` among them makes the variant an arm of algorithm X alone (one of --algos), so that labels of
    different algorithms (``sac=algo=sac maxlogp=algo=dpsac,select=max-logp``) are one grid.
    """
    name, _, rest = text.partition("=")
    if LABEL_PATTERN.fullmatch(name) is None:
        raise ConfigError(
            f"variant name {name!r} is invalid: must be letters, digits, '.', '_' or '-', "
            "starting with a letter or digit"
        )
    items: list[str] = []
    for piece in rest.split(",") if rest else []:
        if "=" in piece or not items:
            items.append(piece)
        else:
            items[-1] += "," + piece
    algos = [i.partition("=")[2].strip() for i in items if i.partition("=")[0].strip() == "algo"]
    items = [i for i in items if i.partition("=")[0].strip() != "algo"]
    if len(algos) > 1:
        raise ConfigError(f"variant {name!r} names algo {len(algos)} times: give it once")
    try:
        return Variant(name, parse_overrides(items), algos[0] if algos else None)
    except ConfigError as e:
        raise ConfigError(f"variant {name!r}: {e}") from None


# --- the grid


@dataclass(frozen=True)
class Plan:
    """The runs of one sweep, in the order they start, and where the sweep keeps its records."""

    out: Path
    configs: tuple[Config, ...]
    cpus_per_run: int = 1
    population: int = 1  # seeds of one configuration trained together in one process

    @property
    def records(self) -> Path:
        return self.out / SWEEP_DIR


def _unique(name: str, values: Sequence[Any]) -> None:
    repeated = sorted({str(v) for v in values if list(values).count(v) > 1})
    if repeated:
        raise ConfigError(f"{name} repeats {', '.join(repeated)}: give each once")


def plan(
    *,
    out: str | os.PathLike[str],
    algos: Sequence[str] | None = None,
    envs: Sequence[str] | None = None,
    seeds: Sequence[int] | None = None,
    preset: str | None = None,
    overrides: Mapping[str, Any] | None = None,
    variants: Sequence[Variant] = (),
    impls: Sequence[str] = ("dpsac",),
    cpus_per_run: int = 1,
    population: int = 1,
) -> Plan:
    """The grid as configurations; ConfigError (before anything is written) for bad input.

    A preset gives the axes not given. With variants each (algo, variant) pair is one label: the variant's
    name when there is one algo, else ``<algo>-<name>``; a variant naming its algo is paired with that one alone,
    under its name. Every run's configuration is validated here, with its
    variant's overrides too: a value that no run could start with (``tau=9``) is bad input for the sweep, named
    with its variant, before any run is written. ``impls``: who trains each configuration (dpsac,
    or sb3 for Stable-Baselines3's, labelled sb3-<label>). ``population``: how many seeds of one configuration
    a worker trains together (see ``populations``).
    """
    from dpsac.agents import algorithm, resolve  # here: dpsac.report imports this package, and never the agents
    from dpsac.train import implementation  # as the agents: dpsac.report imports this package, never a trainer

    if preset is not None:
        if preset not in PRESETS:
            raise ConfigError(f"preset={preset!r} is invalid: must be one of {', '.join(PRESETS)}")
        algos = PRESETS[preset]["algos"] if algos is None else algos
        envs = PRESETS[preset]["envs"] if envs is None else envs
        seeds = PRESETS[preset]["seeds"] if seeds is None else seeds
    if algos is None or envs is None or seeds is None:
        raise ConfigError("a sweep needs --algos, --envs and --seeds (or --preset paper for the paper's grid)")
    for name, values in (("algos", algos), ("envs", envs), ("seeds", seeds)):
        if not values:
            raise ConfigError(f"{name} is empty: give at least one")
        _unique(name, values)
    for a in algos:
        algorithm(a)  # a name not registered is bad input for the sweep
    for v in variants:
        if v.algo is not None and v.algo not in algos:
            raise ConfigError(
                f"variant {v.name!r}: algo={v.algo!r} is invalid: must be one of --algos ({', '.join(algos)})"
            )
    _unique("variants", [v.name for v in variants])
    _unique("impls", impls)
    for impl in impls:
        if impl not in IMPLS:
            raise ConfigError(f"impl={impl!r} is invalid: must be one of {', '.join(IMPLS)}")
    if not isinstance(cpus_per_run, int) or cpus_per_run < 1:
        raise ConfigError(f"cpus_per_run={cpus_per_run!r} is invalid: must be a positive integer")
    if not isinstance(population, int) or isinstance(population, bool) or population < 1:
        raise ConfigError(f"population={population!r} is invalid: must be a positive integer")
    for key in [*(overrides or {}), *(k for v in variants for k in v.overrides)]:
        check_key(key)
    out_path = Path(out)
    runs.check_writable(out_path)
    for env_id in envs:  # an unknown or discrete task is bad input for the sweep, before any run is written
        probe, _ = make_env(env_id)
        probe.close()
    base: dict[str, Any] = {**(overrides or {}), "out": str(out_path), "threads": cpus_per_run}
    configs: list[Config] = []
    # seed-major: a sweep stopped early has every algorithm on every task at the same seeds, comparable
    for seed in seeds:
        for env in envs:
            for algo in algos:
                arms: Sequence[Variant | None] = [v for v in variants if v.algo in (None, algo)] or [None]
                if variants and arms == [None]:
                    continue  # every variant names another algorithm
                for variant, impl in itertools.product(arms, impls):
                    label = None
                    if variant is not None:
                        own = len(algos) == 1 or variant.algo is not None
                        label = variant.name if own else f"{algo}-{variant.name}"
                        label = f"sb3-{label}" if impl == "sb3" else label
                    cfg = Config(algo=algo, env=env, seed=seed, label=label, impl=impl, **base)  # type: ignore[arg-type]
                    resolve(cfg)  # the grid and --set: a bad value here is bad for the whole sweep
                    implementation(cfg)  # and what its implementation cannot train
                    if variant is not None:
                        cfg = cfg.replace(**variant.overrides)
                        try:
                            resolve(cfg)
                        except ConfigError as e:
                            raise ConfigError(f"variant {variant.name!r}: {e}") from None
                    configs.append(cfg)
    return Plan(out_path, tuple(configs), cpus_per_run, population)


def _without_seed(cfg: Config) -> str:
    """What a population's members share: the whole configuration but the seed."""
    return json.dumps({k: v for k, v in cfg.to_dict().items() if k != "seed"}, sort_keys=True, default=str)


def populations(configs: Sequence[Config], size: int) -> list[list[Config]]:
    """``configs`` as the units a worker trains: the seeds of each configuration ``size`` at a time.

    Members of one unit differ in their seed alone, in the order the configs come (the plan's: --seeds' order).
    Units go by round: the first ``size`` seeds of every configuration, then the next, as a seed-major plan
    does with single runs. ``size=1``: every config alone, in its order.
    """
    if size == 1:
        return [[cfg] for cfg in configs]
    by_key: dict[str, list[Config]] = {}
    for cfg in configs:
        by_key.setdefault(_without_seed(cfg), []).append(cfg)
    chunks = [[members[i : i + size] for i in range(0, len(members), size)] for members in by_key.values()]
    return [c[r] for r in range(max(map(len, chunks), default=0)) for c in chunks if r < len(c)]
