"""The final policy as a file pair that runs with numpy alone: policy.safetensors + policy.json.

The deterministic policy of SPEC A4: for SAC and DP-SAC each member's mean action tanh(mean_k), chosen
by the selection rule evaluated at those actions (or a fixed member); for TD3 the actor's tanh(mu(s)).
Actions come out in the task's own units (rescaled from [-1, 1] to its bounds).
"""

from __future__ import annotations

import hashlib
import json
import logging
import math
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np
from safetensors import SafetensorError, safe_open
from safetensors.numpy import load_file, save_file

from dpsac import selection
from dpsac.config import ConfigError

if TYPE_CHECKING:
    from dpsac.config import Config
    from dpsac.envs import Spaces

FORMAT = "dpsac-policy"
FORMAT_VERSION = 2  # 2: the description carries the arrays' sha256; 1 (no digest) still loads, with a warning
_LOG_2PI = math.log(2.0 * math.pi)
KINDS = ("squashed_gaussian", "deterministic")
log = logging.getLogger(__name__)


def _sibling(stem: Path, suffix: str) -> Path:
    return stem.with_name(stem.name + suffix)


def arrays_sha256(arrays: Mapping[str, np.ndarray]) -> str:
    """The digest of a policy's arrays: each name, dtype, shape and bytes, in name order."""
    h = hashlib.sha256()
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(f"{name}|{a.dtype.str}|{list(a.shape)}|".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def write_policy(stem: Path, layers: Sequence[Mapping[str, np.ndarray]], meta: dict[str, Any]) -> None:
    """Write ``<stem>.safetensors`` + ``<stem>.json``.

    The JSON also goes into the safetensors header, so that the .safetensors file alone is self-contained; both
    carry the arrays' sha256, which ``load_policy`` checks.
    """
    from dpsac.runs.files import atomic_write_json

    arrays = {f"layers.{i}.{k}": np.ascontiguousarray(v) for i, layer in enumerate(layers) for k, v in layer.items()}
    full = {"format": FORMAT, "format_version": FORMAT_VERSION, **meta, "sha256": arrays_sha256(arrays)}
    tmp = _sibling(stem.with_name("." + stem.name), ".safetensors.tmp")
    try:
        save_file(arrays, str(tmp), metadata={FORMAT: json.dumps(full)})
        atomic_write_json(_sibling(stem, ".json"), full)
        # safetensors creates its file private (0600); a policy is for sharing, so give it the JSON's umask mode
        shutil.copymode(_sibling(stem, ".json"), tmp)
        tmp.replace(_sibling(stem, ".safetensors"))
    finally:
        tmp.unlink(missing_ok=True)  # a write that failed half-way (a full disk) leaves nothing behind


def save_agent_policy(
    run_dir: Path, cfg: Config, spaces: Spaces, params: Sequence[Mapping[str, Any]], step: int
) -> None:
    """A run's final deterministic policy, from the agent's policy parameters (JAX or numpy arrays)."""
    from dpsac.agents import algorithm  # here, not above: dpsac.report imports this module and never the agents
    from dpsac.nets import LOG_STD_MAX, LOG_STD_MIN  # JAX: only the side that trained the policy writes it

    layers = [{k: np.asarray(v) for k, v in layer.items()} for layer in params]
    write_policy(
        run_dir / "policy",
        layers,
        {
            "algo": cfg.algo,
            "env": cfg.env,
            "kind": algorithm(cfg.algo).policy_kind,
            **spaces.to_dict(),
            "n_members": int(layers[0]["w"].shape[0]),
            "hidden": list(cfg.hidden),
            "activation": "relu",
            "log_std_bounds": [LOG_STD_MIN, LOG_STD_MAX],
            "select": cfg.select,
            "eval_policy": cfg.eval_policy,
            "step": step,
        },
    )


@dataclass
class Policy:
    """A deterministic policy: ``policy(obs)`` maps observations [D] or [B, D] to actions in task units.

    It runs with numpy alone: no JAX, no optimizer, no replay buffer. For SAC and DP-SAC each member's mean
    action tanh(mean_k), chosen by the run's selection rule evaluated at those actions (or the member that
    ``--eval-policy`` fixes); for TD3 the actor's tanh(mu(s)). Made by ``load_policy``.

    Attributes:
        layers: each layer as (weights [members, in, out], biases [members, out]).
        meta: the description of ``policy.json``: algorithm and task, observation and action sizes, action
            bounds, number of policies, log-std bounds, selection rule, ``eval_policy``, the step written at.
    """

    layers: list[tuple[np.ndarray, np.ndarray]]  # (w [K, in, out], b [K, out])
    meta: dict[str, Any]

    @property
    def act_low(self) -> np.ndarray:
        """The task's lower action bounds [A]."""
        return np.asarray(self.meta["act_low"], np.float32)

    @property
    def act_high(self) -> np.ndarray:
        """The task's upper action bounds [A]."""
        return np.asarray(self.meta["act_high"], np.float32)

    def normalized(self, obs: np.ndarray) -> np.ndarray:
        """Actions in [-1, 1], the agent's own range, for observations [D] or [B, D] (float32 out)."""
        obs = np.asarray(obs, np.float32)
        single = obs.ndim == 1
        x = obs[None] if single else obs
        if x.shape[-1] != self.meta["obs_dim"]:
            raise ValueError(f"observation has {x.shape[-1]} dims; this policy takes {self.meta['obs_dim']}")
        if self.meta["kind"] == "deterministic":
            a = np.tanh(self._forward(x)[0])
        else:
            a_k, logp = self._mean_actions(x)
            choice = self.meta["eval_policy"]
            if choice == "select":
                m = selection.select(logp, self.meta["select"], "sample", np)  # evaluation: one state, one choice
            else:
                m = np.full(x.shape[0], int(choice) - 1)
            a = a_k[m, np.arange(x.shape[0])]
        a = a.astype(np.float32)
        return a[0] if single else a

    def _forward(self, x: np.ndarray) -> np.ndarray:
        """Every member's network output [K, B, out] for observations x [B, D]."""
        h = np.broadcast_to(x, (self.layers[0][0].shape[0], *x.shape))  # [K, B, D]
        for i, (w, b) in enumerate(self.layers):
            h = np.einsum("mbi,mio->mbo", h, w) + b[:, None, :]
            if i < len(self.layers) - 1:
                h = np.maximum(h, 0.0)
        return h

    def _mean_actions(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """A squashed-Gaussian policy's mean actions tanh(mean_k) [K, B, A] and log pi_k at them [K, B] (SPEC A4)."""
        mean, log_std = np.split(self._forward(x), 2, axis=-1)
        lo, hi = self.meta["log_std_bounds"]
        log_std = np.clip(log_std, lo, hi)
        # log pi_k(tanh(mean_k)): the Gaussian density at its mode minus the tanh log-det
        log_det = 2.0 * (math.log(2.0) - mean - np.logaddexp(0.0, -2.0 * mean))
        return np.tanh(mean), np.sum(-0.5 * _LOG_2PI - log_std - log_det, axis=-1)

    def __call__(self, obs: np.ndarray) -> np.ndarray:
        """Actions in the task's units: ``normalized(obs)`` rescaled from [-1, 1] to the action bounds."""
        a = self.normalized(obs)
        return self.act_low + (a + 1.0) * 0.5 * (self.act_high - self.act_low)

    @property
    def n_members(self) -> int:
        """The number of policies: 2 for DP-SAC (or K), 1 for SAC and TD3."""
        return int(self.layers[0][0].shape[0])

    def member(self, k: int) -> Policy:
        """Member k alone (counted from 1, as ``--eval-policy`` counts): DP-SAC's policy k without the selection."""
        if not (isinstance(k, int) and 1 <= k <= self.n_members):
            raise ConfigError(f"member={k!r} is invalid: this policy has members 1..{self.n_members}")
        layers = [(w[k - 1 : k], b[k - 1 : k]) for w, b in self.layers]
        return Policy(layers=layers, meta={**self.meta, "n_members": 1, "eval_policy": "1", "member": k})


def load_policy(path: str | Path) -> Policy:
    """Load a policy: a run directory (its policy.safetensors + policy.json), or the path of either file of a
    pair ``<name>.safetensors`` + ``<name>.json`` (such as ``dpsac export --format safetensors`` writes).

    A .safetensors file without its JSON still loads: its header carries the same description. Nothing is
    unpickled or imported: the arrays are read through safetensors, the description through JSON, and both are
    checked (the arrays against the description's sha256, every field of the description against what a
    policy can be) before anything runs.

    Args:
        path: a run directory, or a policy file of either kind.

    Returns:
        The policy, callable on observations: ``load_policy(run_dir)(obs)``.

    Raises:
        ConfigError: no policy there (a run not finished yet), or a file that is not an intact dpsac policy;
            one line naming the path.
    """
    p = Path(path)
    try:
        return _load_policy(p)
    except ConfigError:
        raise
    except (ValueError, KeyError, TypeError, AttributeError, OSError, SafetensorError) as e:
        # a corrupt or foreign file: one line naming it, never a traceback from the JSON or safetensors parser
        raise ConfigError(f"{str(p)!r} is not a readable dpsac policy ({type(e).__name__}: {e})") from e


def _load_policy(p: Path) -> Policy:
    if not p.exists():
        raise ConfigError(f"{str(p)!r} does not exist: give a run directory or a policy file")
    stem = p / "policy" if p.is_dir() else p.with_suffix("")
    meta_path, arrays_path = _sibling(stem, ".json"), _sibling(stem, ".safetensors")
    if not arrays_path.exists():
        if p.is_dir():
            raise ConfigError(f"{str(p)!r} holds no policy.json + policy.safetensors (has the run finished?)")
        raise ConfigError(f"{str(arrays_path)!r} does not exist")
    if meta_path.exists():
        meta = json.loads(meta_path.read_bytes().decode())
    else:
        with safe_open(str(arrays_path), "numpy") as f:
            header = (f.metadata() or {}).get(FORMAT)
        if header is None:
            raise ConfigError(f"{str(arrays_path)!r} has no {meta_path.name} beside it and no description inside")
        meta, meta_path = json.loads(header), arrays_path
    if not isinstance(meta, dict) or meta.get("format") != FORMAT or meta.get("format_version") not in (1, 2):
        raise ConfigError(f"{str(meta_path)!r} is not a {FORMAT} file (format_version 1 or 2)")
    arrays = load_file(str(arrays_path))
    if meta["format_version"] == 1:
        log.warning("%s carries no checksum (a policy file older than dpsac's format 2): its arrays are unchecked", p)
    elif arrays_sha256(arrays) != meta.get("sha256"):
        raise ConfigError(
            f"{str(arrays_path)!r} is damaged: its arrays do not match the sha256 in {str(meta_path)!r}; "
            "refusing to play it (copy the run's policy files again)"
        )
    return Policy(layers=_check_layers(arrays, _check_meta(meta, meta_path), arrays_path), meta=meta)


def _check_meta(meta: dict[str, Any], path: Path) -> dict[str, Any]:
    """Every field a policy is run by, checked against what it can be: a foreign file is one line, not a
    traceback from the middle of an episode."""
    from dpsac.agents import names  # as in save_agent_policy
    from dpsac.config import SELECTS

    def bad(field: str, allowed: str) -> ConfigError:
        value = meta.get(field, "<missing>")
        return ConfigError(f"{str(path)!r} is not a usable dpsac policy: {field}={value!r}; it must be {allowed}")

    def count(field: str) -> int:
        v = meta.get(field)
        if not (isinstance(v, int) and not isinstance(v, bool) and v > 0):
            raise bad(field, "a positive integer")
        return v

    if meta.get("algo") not in names():
        raise bad("algo", f"one of {', '.join(names())}")
    if not (isinstance(meta.get("env"), str) and meta["env"]):
        raise bad("env", "the task's Gymnasium id")
    if meta.get("kind") not in KINDS:
        raise bad("kind", f"one of {', '.join(KINDS)}")
    count("obs_dim")
    act_dim, n_members = count("act_dim"), count("n_members")
    for field in ("act_low", "act_high"):
        v = meta.get(field)
        if not (isinstance(v, list) and len(v) == act_dim and all(_finite(x) for x in v)):
            raise bad(field, f"a list of {act_dim} finite numbers")
    bounds = meta.get("log_std_bounds")
    if meta["kind"] == "squashed_gaussian":
        if not (isinstance(bounds, list) and len(bounds) == 2 and all(_finite(x) for x in bounds)):
            raise bad("log_std_bounds", "two finite numbers")
        if meta.get("select") not in SELECTS:
            raise bad("select", f"one of {', '.join(SELECTS)}")
        members = [str(k) for k in range(1, n_members + 1)]
        if meta.get("eval_policy") not in ("select", *members):
            raise bad("eval_policy", f"one of select, {', '.join(members)}")
    elif n_members != 1:
        raise bad("n_members", "1 for a deterministic policy")
    if meta.get("step") is not None and not (isinstance(meta["step"], int) and not isinstance(meta["step"], bool)):
        raise bad("step", "an integer")
    return meta


def _finite(x: object) -> bool:
    return isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)


def _check_layers(
    arrays: Mapping[str, np.ndarray], meta: Mapping[str, Any], path: Path
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The layers as (w [K, in, out], b [K, out]), each fitting the last and the description's sizes."""
    n = len(arrays) // 2
    names = {f"layers.{i}.{k}" for i in range(n) for k in ("w", "b")}
    if n == 0 or set(arrays) != names:
        raise ConfigError(f"{str(path)!r} is not a usable dpsac policy: arrays {sorted(arrays)[:6]}, not layers.I.w/b")
    out_dim = meta["act_dim"] * (2 if meta["kind"] == "squashed_gaussian" else 1)
    layers, width = [], meta["obs_dim"]
    for i in range(n):
        w, b = arrays[f"layers.{i}.w"], arrays[f"layers.{i}.b"]
        ok = w.ndim == 3 and b.ndim == 2 and w.shape[0] == b.shape[0] == meta["n_members"] and w.shape[1] == width
        ok = ok and b.shape[1] == w.shape[2] and w.dtype.kind == "f" and b.dtype.kind == "f"
        if not ok:
            raise ConfigError(
                f"{str(path)!r} is not a usable dpsac policy: layer {i} has shapes {w.shape} and {b.shape}, which do "
                f"not fit {meta['n_members']} members taking {width} inputs"
            )
        layers.append((w, b))
        width = w.shape[2]
    if width != out_dim:
        raise ConfigError(f"{str(path)!r} is not a usable dpsac policy: {width} outputs for act_dim={meta['act_dim']}")
    return layers
