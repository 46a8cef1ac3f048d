"""The algorithms dpsac trains, each said once: its agent, its configuration rules, how it acts, its policy file
and its Stable-Baselines3 counterpart. Everything outside ``agents/`` asks here instead of comparing names.

Importing it imports no JAX: a configuration is resolved, and a policy file checked, before ``--threads`` has
configured JAX (``dpsac.device``); an agent's module is imported when ``make`` first builds one.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from dpsac import config
from dpsac.config import LABEL_PATTERN, Config, ConfigError

if TYPE_CHECKING:
    from dpsac.agents.base import Agent
    from dpsac.envs import Spaces

PolicyKind = Literal["squashed_gaussian", "deterministic"]


@dataclass(frozen=True)
class Algorithm:
    """What one algorithm is, for everything outside ``agents/``.

    Attributes:
        name: ``--algo``'s value, and the ``<algo>`` part of its run directories.
        label: its name in prose and tables ("DP-SAC").
        make: builds its agent from a resolved configuration and the task's spaces.
        policy_kind: its policy network, which acts in training and at evaluation, and which ``policy.json``
            names: ``squashed_gaussian`` (K members, sampled in training) or ``deterministic`` (an actor).
        n_policies: the policy members K where ``--n-policies`` is not given.
        any_n_policies: whether ``--n-policies`` may give another K (DP-SAC's ensemble).
        options: the ``Config`` fields it reads beyond those every algorithm reads (the run's and Table 1's).
        sb3: the Stable-Baselines3 class that trains it with ``impl=sb3``; None where there is none.
    """

    name: str
    label: str
    make: Callable[[Config, Spaces], Agent]
    policy_kind: PolicyKind
    n_policies: int = 1
    any_n_policies: bool = False
    options: frozenset[str] = frozenset()
    sb3: str | None = None

    @property
    def stochastic(self) -> bool:
        """Whether it acts by sampling, with a density and a temperature (which the bias diagnostic reads)."""
        return self.policy_kind == "squashed_gaussian"


_ALGORITHMS: dict[str, Algorithm] = {}


def register(algorithm: Algorithm) -> Algorithm:
    """Add ``algorithm`` under its name; a name taken or not fit for a directory, or an option that is not a
    ``Config`` field, is refused (ValueError)."""
    if algorithm.name in _ALGORITHMS:
        raise ValueError(f"algorithm {algorithm.name!r} is registered already")
    if LABEL_PATTERN.fullmatch(algorithm.name) is None:
        raise ValueError(f"algorithm name {algorithm.name!r} cannot name a run directory")
    unknown = sorted(algorithm.options - {f.name for f in dataclasses.fields(Config)})
    if unknown:
        raise ValueError(f"algorithm {algorithm.name!r}: options {unknown} are not Config fields")
    _ALGORITHMS[algorithm.name] = algorithm
    return algorithm


def unregister(name: str) -> None:
    """Remove the algorithm ``name`` (a KeyError where there is none)."""
    del _ALGORITHMS[name]


def names() -> tuple[str, ...]:
    """The registered algorithms' names, in the order they were registered."""
    return tuple(_ALGORITHMS)


def algorithm(name: object) -> Algorithm:
    """The algorithm ``name``; any other value is a ``ConfigError`` naming the registered ones."""
    found = _ALGORITHMS.get(name) if isinstance(name, str) else None
    if found is None:
        raise ConfigError(f"algo={name!r} is invalid: must be one of {', '.join(_ALGORITHMS)}")
    return found


def make_agent(cfg: Config, spaces: Spaces) -> Agent:
    """The agent of ``cfg.algo`` for a resolved configuration and the task's spaces."""
    return algorithm(cfg.algo).make(cfg, spaces)


def resolve(cfg: Config) -> Config:
    """Fill the ``None`` defaults that depend on the task or the algorithm, then ``validate``.

    ``target_entropy`` stays ``None`` here (it needs the action space); the agent resolves it.
    """
    cfg = config.resolve_task(cfg)
    if cfg.n_policies is None:
        cfg = cfg.replace(n_policies=algorithm(cfg.algo).n_policies)
    validate(cfg)
    return cfg


def validate(cfg: Config) -> None:
    """Raise ``ConfigError`` naming the first bad value: the algorithm's name, every field's own range
    (``config.validate``), then what the algorithm allows."""
    algo = algorithm(cfg.algo)
    config.validate(cfg)
    if cfg.n_policies is not None and not algo.any_n_policies and cfg.n_policies != algo.n_policies:
        ensembles = " or ".join(a.name for a in _ALGORITHMS.values() if a.any_n_policies)
        raise ConfigError(
            f"n_policies={cfg.n_policies!r} is invalid: must be {algo.n_policies} for {algo.name} "
            f"(use --algo {ensembles})"
        )


def _sac_agent(cfg: Config, spaces: Spaces) -> Agent:
    from dpsac.agents.sac import SACAgent  # JAX comes with the agent, once --threads has configured it

    return SACAgent(cfg, spaces)


def _td3_agent(cfg: Config, spaces: Spaces) -> Agent:
    from dpsac.agents.td3 import TD3Agent  # as _sac_agent

    return TD3Agent(cfg, spaces)


_SAC_OPTIONS = frozenset(
    {
        "init_alpha",
        "alpha_lr",
        "target_entropy",
        "autotune",
        "n_policies",
        "select",
        "select_scope",
        "alpha_per_policy",
        "tanh_eps",
        "eval_policy",
        "target_update_interval",
    }
)
_TD3_OPTIONS = frozenset({"exploration_noise", "policy_noise", "noise_clip", "policy_delay"})

# config.Algo's order, which --algo's help and every "must be one of" list
register(
    Algorithm(
        "dpsac",
        "DP-SAC",
        _sac_agent,
        "squashed_gaussian",
        n_policies=2,
        any_n_policies=True,
        options=_SAC_OPTIONS,
    )
)
register(Algorithm("sac", "SAC", _sac_agent, "squashed_gaussian", options=_SAC_OPTIONS, sb3="SAC"))
register(Algorithm("td3", "TD3", _td3_agent, "deterministic", options=_TD3_OPTIONS, sb3="TD3"))
