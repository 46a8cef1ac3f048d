"""The typed configuration of a run.

Every field carries its help text and where its default comes from (``source``); the command
line (``dpsac train --help``) is generated from these fields, so the two cannot drift.
Defaults follow Table 1 of the paper; "SPEC An" names ambiguity An of docs/specification.md, where each is resolved.
TD3's defaults follow its own paper.
"""

from __future__ import annotations

import dataclasses
import importlib.util
import math
import re
from dataclasses import dataclass, field
from typing import Any, Literal, get_args

Algo = Literal["dpsac", "sac", "td3"]
Select = Literal["min-logp", "max-logp"]
SelectScope = Literal["sample", "batch"]
EvalPolicy = Literal["select", "1", "2"]
Device = Literal["auto", "cpu", "cuda"]
Impl = Literal["dpsac", "sb3"]
MatmulDtype = Literal["float32", "bfloat16"]
BufferDevice = Literal["auto", "host", "device"]

ALGOS: tuple[str, ...] = get_args(Algo)
IMPLS: tuple[str, ...] = get_args(Impl)
SELECTS: tuple[str, ...] = get_args(Select)
# A label names a directory: no separators, no '.' or '..', nothing a shell must quote.
LABEL_PATTERN = re.compile(r"[A-Za-z0-9][A-Za-z0-9._-]*")

# Random exploration steps of the paper's four tasks (Table 1), matched on the task name so that
# every version (-v4, -v5) gets its preset.
EXPLORATION_PRESETS: dict[str, int] = {"Ant": 25_000, "HalfCheetah": 25_000, "Hopper": 1_000, "Walker2d": 1_000}
# Other tasks: CleanRL's `learning_starts`, a common default for SAC-family agents.
EXPLORATION_DEFAULT = 5_000


class ConfigError(ValueError):
    """A bad value given by the user; its message is one line naming the value and what is allowed."""


def _f(default: Any, help: str, source: str = "", **extra: Any) -> Any:
    return field(default=default, metadata={"help": help, "source": source, **extra})


@dataclass(frozen=True)
class Config:
    """One training run: every setting, each field one flag of ``dpsac train`` (``--total-steps`` is
    ``total_steps``).

    Frozen: ``cfg.replace(total_steps=50_000)`` makes a changed copy. A default of ``None`` means "resolved
    from the task or algorithm" when the run starts (see ``dpsac.agents.resolve``): the exploration steps from
    the task's name, the number of policies from the algorithm, the target entropy from the action space. Values are
    checked when a run starts (``train`` raises ``ConfigError`` naming the first bad one), not here.
    Defaults follow Table 1 of the paper; TD3's follow its own paper.
    """

    # --- the run
    algo: Algo = _f("dpsac", "algorithm: dpsac (Dual-Policy SAC), sac (SAC v2) or td3", "paper")
    env: str = _f(
        "Hopper-v5",
        "Gymnasium id with a continuous Box action space; also 'module:EnvId' or 'module:Class'",
        "SPEC A6 (-v5 tasks)",
    )
    seed: int = _f(0, "random seed of networks, buffer, exploration and environments")
    out: str = _f("runs", "root of run directories: <out>/<env>/<algo>/seed_<k>/")
    label: str | None = _f(
        None,
        "name of the run in results and its directory's <algo> part, <out>/<env>/<label>/seed_<k>/; "
        "default: the algo, or sb3-<algo> with impl=sb3 (a sweep's variants set it)",
    )
    impl: Impl = _f(
        "dpsac",
        "who trains the agent: dpsac, or sb3 (Stable-Baselines3's sac or td3 at these settings, evaluated by "
        "dpsac's protocol into the same files, for parity checks; pip install 'dpsac[bench]')",
    )
    total_steps: int = _f(1_000_000, "environment steps to train for", "Table 1")
    exploration_steps: int | None = _f(
        None,
        "uniform random actions for the first N steps; default 25k for Ant/HalfCheetah, "
        f"1k for Hopper/Walker2d, {EXPLORATION_DEFAULT} for other tasks",
        "Table 1; other tasks: CleanRL",
    )
    eval_every: int = _f(5_000, "evaluate every N environment steps (and at the end)", "Table 1")
    eval_episodes: int = _f(10, "deterministic episodes per evaluation", "Table 1")
    bias_episodes: int = _f(
        0,
        "also, at each evaluation, N episodes of the policy as it acts in training, for the estimation-bias "
        "diagnostic in eval.csv (critics' estimate against the realised soft return, entropy part apart); 0: off",
        "TD3 paper, Figs. 1-2",
    )
    log_every: int = _f(1_000, "write a progress.csv row every N environment steps")
    checkpoint_every: int = _f(25_000, "write the resumable checkpoint every N environment steps (and at the end)")
    device: Device = _f("auto", "where JAX runs: auto (GPU if JAX sees one), cpu or cuda")
    buffer_device: BufferDevice = _f(
        "auto",
        "where the replay buffer's contents live: host (numpy; minibatches sent each step), device (JAX arrays "
        "beside the networks; insertion and sampling inside the jitted step), or auto (device on a GPU, else host); "
        "the same minibatches either way",
    )
    env_processes: bool = _f(
        False,
        "step each seed's training task in a process of its own, so that a population's tasks step in parallel "
        "(for many seeds with spare cores, as on a GPU machine; the same episodes for the same actions)",
    )
    matmul_dtype: MatmulDtype = _f(
        "float32",
        "dtype of the networks' matmul inputs: float32, or bfloat16 (accumulated in float32; parameters, optimizer "
        "and every other operation stay float32) for CPUs with AMX and GPUs with tensor cores; at 256x256 on a "
        "CPU it is not always faster end to end (measure with dpsac bench)",
    )
    threads: int | None = _f(None, "CPU threads for XLA (default: all cores); 1 pins a run to one core, as sweeps do")
    wandb: bool = _f(
        False, "also log to Weights & Biases (pip install 'dpsac[wandb]'); with WANDB_MODE=offline, no network needed"
    )
    wandb_project: str = _f("dpsac", "Weights & Biases project of --wandb runs")

    # --- Table 1, shared by all three algorithms
    actor_lr: float = _f(3e-4, "Adam learning rate of the policy (actor)", "Table 1")
    critic_lr: float = _f(3e-4, "Adam learning rate of the critics", "Table 1")
    gamma: float = _f(0.99, "discount", "Table 1")
    buffer_size: int = _f(1_000_000, "replay buffer capacity (transitions)", "Table 1")
    hidden: tuple[int, ...] = _f((256, 256), "hidden layer widths of every network (ReLU)", "Table 1")
    batch_size: int = _f(256, "minibatch size", "Table 1 (SPEC A5)")
    tau: float = _f(0.005, "target smoothing coefficient, in (0, 1]; polyak = 1 - tau", "Table 1")
    target_update_interval: int = _f(1, "update the target critics every N gradient steps", "Table 1")
    updates_per_step: int = _f(1, "gradient steps per environment step", "Table 1")
    reward_scale: float = _f(1.0, "multiply rewards by this before storing them", "Table 1")

    # --- SAC and DP-SAC
    init_alpha: float = _f(0.2, "initial temperature alpha", "Table 1")
    alpha_lr: float = _f(3e-4, "Adam learning rate of log alpha", "Table 1")
    target_entropy: float | None = _f(None, "target entropy; default -dim(A)", "Table 1")
    autotune: bool = _f(True, "learn alpha towards the target entropy (off: alpha stays init_alpha)", "SAC v2")
    n_policies: int | None = _f(
        None, "policy ensemble size K; default 2 for dpsac, 1 for sac (K=1 is exactly SAC)", "Algorithm 1"
    )
    select: Select = _f(
        "min-logp",
        "selection rule: min-logp (the paper's formulas) or max-logp (its words: least sampled entropy)",
        "SPEC A1",
    )
    select_scope: SelectScope = _f(
        "sample", "select per transition (sample) or once per minibatch by mean log-prob (batch)", "SPEC A2"
    )
    alpha_per_policy: bool = _f(False, "one temperature per policy instead of one shared", "SPEC A3")
    tanh_eps: float = _f(
        1e-6,
        "tanh correction of the training log-density: log(1 - a^2 + eps), as Stable-Baselines3 and CleanRL write it "
        "with 1e-6, which caps the charge of a saturated action; 0 is the exact log(1 - tanh(u)^2)",
        "SB3, CleanRL; docs/parity",
    )
    eval_policy: EvalPolicy = _f(
        "select",
        "acting policy at evaluation: select (the rule on the mean actions), or always policy 1 or 2",
        "SPEC A4",
    )

    # --- TD3
    exploration_noise: float = _f(0.1, "TD3: std of Gaussian action noise when acting", "TD3 paper")
    policy_noise: float = _f(0.2, "TD3: std of target policy smoothing noise", "TD3 paper")
    noise_clip: float = _f(0.5, "TD3: clip of target policy smoothing noise", "TD3 paper")
    policy_delay: int = _f(2, "TD3: critic updates per actor and target update", "TD3 paper")

    @property
    def run_label(self) -> str:
        """The run's name in results and its directory: the label, else the algo (sb3-<algo> for SB3's, so
        that its runs stand beside dpsac's own of the algo, never in their directory)."""
        if self.label is not None:
            return self.label
        return f"sb3-{self.algo}" if self.impl == "sb3" else self.algo

    @property
    def polyak(self) -> float:
        """The paper's rho: Qtarg <- rho * Qtarg + (1 - rho) * Q."""
        return 1.0 - self.tau

    def to_dict(self) -> dict[str, Any]:
        """Plain data for JSON (``hidden`` as a list), as ``config.json`` stores it."""
        d = dataclasses.asdict(self)
        d["hidden"] = list(self.hidden)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Config:
        """The inverse of ``to_dict``; a key that is not a field raises ``ConfigError`` naming it."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ConfigError(f"unknown configuration key(s) {unknown}; allowed: {sorted(names)}")
        d = dict(d)
        if "hidden" in d:
            d["hidden"] = tuple(d["hidden"])
        return cls(**d)

    def replace(self, **changes: Any) -> Config:
        """A copy with the given fields changed (``dataclasses.replace``)."""
        return dataclasses.replace(self, **changes)


def task_name(env_id: str) -> str:
    """'Hopper-v5' -> 'Hopper'; 'pkg:Foo-v1' -> 'Foo'."""
    base = env_id.rsplit(":", 1)[-1].rsplit("/", 1)[-1]
    head, sep, tail = base.rpartition("-v")
    return head if sep and tail.isdigit() else base


def resolve_task(cfg: Config) -> Config:
    """Fill the ``None`` defaults that depend on the task (the exploration steps).

    The algorithm's (``n_policies``) and the checks come with ``dpsac.agents.resolve``, which calls this first.
    """
    if cfg.exploration_steps is None:
        return dataclasses.replace(
            cfg, exploration_steps=EXPLORATION_PRESETS.get(task_name(cfg.env), EXPLORATION_DEFAULT)
        )
    return cfg


def _check(ok: bool, name: str, value: Any, allowed: str) -> None:
    if not ok:
        raise ConfigError(f"{name}={value!r} is invalid: must be {allowed}")


def validate(cfg: Config) -> None:
    """Raise ``ConfigError`` naming the first bad value and what is allowed; what depends on the algorithm (its
    name among those registered, the policy members it allows) is ``dpsac.agents.validate``'s."""
    literal_fields: dict[str, tuple[str, ...]] = {
        "select": get_args(Select),
        "select_scope": get_args(SelectScope),
        "eval_policy": get_args(EvalPolicy),
        "device": get_args(Device),
        "impl": get_args(Impl),
        "matmul_dtype": get_args(MatmulDtype),
        "buffer_device": get_args(BufferDevice),
    }
    for name, allowed in literal_fields.items():
        value = getattr(cfg, name)
        _check(value in allowed, name, value, "one of " + ", ".join(allowed))
    _check(isinstance(cfg.env, str) and cfg.env.strip() != "", "env", cfg.env, "a non-empty Gymnasium id")
    _check(isinstance(cfg.out, str) and cfg.out.strip() != "", "out", cfg.out, "a directory path (default: runs)")
    _check(
        cfg.label is None or (isinstance(cfg.label, str) and LABEL_PATTERN.fullmatch(cfg.label) is not None),
        "label",
        cfg.label,
        "letters, digits, '.', '_' or '-', starting with a letter or digit (it names a directory)",
    )
    positive_ints = [
        "total_steps",
        "eval_every",
        "eval_episodes",
        "log_every",
        "checkpoint_every",
        "buffer_size",
        "batch_size",
        "target_update_interval",
        "updates_per_step",
        "policy_delay",
    ]
    for name in positive_ints:
        value = getattr(cfg, name)
        _check(isinstance(value, int) and value > 0, name, value, "a positive integer")
    _check(isinstance(cfg.seed, int) and 0 <= cfg.seed < 2**31, "seed", cfg.seed, "an integer in [0, 2^31)")
    _check(
        cfg.exploration_steps is None or (isinstance(cfg.exploration_steps, int) and cfg.exploration_steps >= 0),
        "exploration_steps",
        cfg.exploration_steps,
        "a non-negative integer",
    )
    _check(
        isinstance(cfg.bias_episodes, int) and not isinstance(cfg.bias_episodes, bool) and cfg.bias_episodes >= 0,
        "bias_episodes",
        cfg.bias_episodes,
        "a non-negative integer (0: no bias diagnostic)",
    )
    _check(
        cfg.threads is None or (isinstance(cfg.threads, int) and cfg.threads > 0),
        "threads",
        cfg.threads,
        "a positive integer",
    )
    for name in ["actor_lr", "critic_lr", "alpha_lr", "init_alpha"]:
        value = getattr(cfg, name)
        _check(_finite(value) and value > 0, name, value, "a positive finite number")
    _check(_finite(cfg.tau) and 0 < cfg.tau <= 1, "tau", cfg.tau, "in (0, 1]")
    _check(_finite(cfg.gamma) and 0 <= cfg.gamma <= 1, "gamma", cfg.gamma, "in [0, 1]")
    _check(_finite(cfg.reward_scale), "reward_scale", cfg.reward_scale, "a finite number")
    _check(_finite(cfg.tanh_eps) and 0 <= cfg.tanh_eps < 1, "tanh_eps", cfg.tanh_eps, "in [0, 1) (0: the exact form)")
    for name in ["exploration_noise", "policy_noise", "noise_clip"]:
        value = getattr(cfg, name)
        _check(_finite(value) and value >= 0, name, value, "a non-negative finite number")
    _check(
        cfg.target_entropy is None or _finite(cfg.target_entropy),
        "target_entropy",
        cfg.target_entropy,
        "a finite number",
    )
    _check(
        len(cfg.hidden) > 0 and all(isinstance(h, int) and h > 0 for h in cfg.hidden),
        "hidden",
        list(cfg.hidden),
        "one or more positive layer widths",
    )
    _check(
        cfg.batch_size <= cfg.buffer_size,
        "batch_size",
        cfg.batch_size,
        f"at most buffer_size ({cfg.buffer_size})",
    )
    # an optional integration: say what to install before anything is written, not at the first log line
    if cfg.wandb and importlib.util.find_spec("wandb") is None:
        raise ConfigError("--wandb needs the wandb package, which is not installed: pip install 'dpsac[wandb]'")
    if cfg.n_policies is not None:
        _check(isinstance(cfg.n_policies, int) and cfg.n_policies >= 1, "n_policies", cfg.n_policies, ">= 1")
        if cfg.eval_policy != "select":
            k = int(cfg.eval_policy)
            _check(
                k <= cfg.n_policies,
                "eval_policy",
                cfg.eval_policy,
                f"'select' or a policy number in 1..{cfg.n_policies}",
            )


def _finite(x: Any) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
