"""Starting runs: ``train`` for one, ``train_population`` for several seeds in one process. Their directories are
prepared and their config.json written alike; then whoever ``cfg.impl`` names trains them, chosen in one place
(``implementation``): dpsac's own ``Trainer`` or a peer's (``dpsac.peers``).

JAX is imported only once a run starts, so that ``--device`` and ``--threads`` can configure it first.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gymnasium as gym

from dpsac import device as devices
from dpsac import env_state, runs
from dpsac.config import Config, ConfigError
from dpsac.envs import EnvFactory, Spaces, check_spaces, make_env
from dpsac.runs import deferred_signals
from dpsac.train.loop import EvalCallback, Trainer
from dpsac.train.task_process import check_sendable

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class Peer:
    """Another library's trainer (``dpsac.peers``), as ``train_population`` uses it: one seed at a time."""

    train: Callable[[Config, Path, bool], None]  # (cfg, run_dir, resume): one run, its config.json written
    unsavable: str  # why a resume of its runs starts a fresh episode, whatever the task


def implementation(cfg: Config) -> Peer | None:
    """Who trains ``cfg``'s runs (``cfg.impl``), chosen here alone, for ``dpsac train`` and a sweep alike: None for
    dpsac's own ``Trainer``, or the peer, which first refuses what it cannot train (ConfigError, before anything is
    written)."""
    if cfg.impl == "sb3":
        from dpsac.peers.sb3 import UNSAVABLE, train_sb3
        from dpsac.peers.sb3_model import check_sb3

        check_sb3(cfg)
        return Peer(train_sb3, UNSAVABLE)
    return None


def train(
    cfg: Config,
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    env: gym.Env | EnvFactory | None = None,
    callbacks: Sequence[EvalCallback] = (),
) -> Path:
    """Train one run and return its run directory, ``<cfg.out>/<cfg.env>/<label>/seed_<cfg.seed>/``.

    What ``dpsac train`` does, from the same ``Config``. The run directory receives ``config.json``,
    ``eval.csv``, ``progress.csv``, TensorBoard events, ``status.json``, the resumable checkpoint and, at the
    end, the final policy (``policy.safetensors`` + ``policy.json``, which ``load_policy`` reads).

    Args:
        cfg: the run's configuration; its ``None`` defaults are resolved here.
        resume: continue the run in the run directory from its latest checkpoint (a fresh start where the
            directory is empty); its configuration must match the saved one, except for the keys that may
            change (``total_steps``, ``device``, ``threads``, ``out`` and the W&B settings).
        overwrite: delete the run directory's contents and start again.
        progress: show a progress bar on stderr (only where it is a terminal).
        env: an environment factory (preferred: called for the training and the evaluation environment) or
            instance, instead of the Gymnasium id; ``cfg.env`` then only names the run directory.
        callbacks: called after each evaluation with its eval.csv row (plus ``run_dir``); one that returns
            ``False`` stops the run there (it is checkpointed and its policy written; ``resume=True`` goes on).

    Returns:
        The run directory.

    Raises:
        ConfigError: a bad value (of ``cfg``, the task or the run directory), before anything is written;
            also a directory that already holds a run while neither ``resume`` nor ``overwrite`` is given.
        DivergenceError: a loss, Q-value, temperature or action became non-finite; the run stopped with
            ``divergence.json`` and keeps its last good checkpoint.
        Interrupted: SIGTERM or a first Ctrl-C; the run checkpointed at the end of its step and stopped.
    """
    return train_population(
        cfg, [cfg.seed], resume=resume, overwrite=overwrite, progress=progress, env=env, callbacks=callbacks
    )[0]


def train_population(
    cfg: Config,
    seeds: Sequence[int],
    *,
    resume: bool = False,
    overwrite: bool = False,
    progress: bool = True,
    env: EnvFactory | gym.Env | None = None,
    callbacks: Sequence[EvalCallback] = (),
) -> list[Path]:
    """Train one run per seed in one process, their networks stacked, and return their run directories.

    What ``dpsac train --seeds`` does. The seeds' networks are stacked along a leading axis and updated by
    one vmapped update. Each seed has its own task, buffer and random streams and writes
    ``<out>/<env>/<algo>/seed_<k>/`` exactly as ``train`` with that seed would; its results match a run alone
    to float rounding (the stacked matmuls may round differently), and its checkpoint is an ordinary run's.

    Args:
        cfg: the configuration every seed shares; ``cfg.seed`` is ignored.
        seeds: one or more distinct seeds.
        resume: continue every seed at the newest step all of them hold a checkpoint of.
        overwrite: delete the seeds' run directories and start again.
        progress: show a progress bar on stderr (only where it is a terminal).
        env: a Gymnasium id's replacement as in ``train``, but a factory: one instance cannot serve
            several seeds.
        callbacks: as in ``train``, called for each seed's row; one that returns ``False`` stops every seed
            at that evaluation.

    Returns:
        The run directories, in the order of ``seeds``.

    Raises:
        ConfigError: bad input as in ``train``, repeated seeds, or a population of which only some seeds
            have a run to resume.
        DivergenceError: at the end, if any seed diverged; a seed that diverges stops alone and the others
            go on.
        Interrupted: as in ``train``; every seed checkpoints.
    """
    seeds = list(seeds)
    _check_population(cfg, seeds, env)
    from dpsac.agents import resolve  # here, not above: dpsac.report imports this package and never the agents

    cfgs = [resolve(dataclasses.replace(cfg, seed=s)) for s in seeds]
    peer = implementation(cfgs[0])
    run_dirs = [runs.run_dir_for(c.out, c) for c in cfgs]
    resuming = [
        runs.prepare_run_dir(d, c, resume=resume, overwrite=overwrite) for c, d in zip(cfgs, run_dirs, strict=True)
    ]
    if len(set(resuming)) > 1:
        fresh = [c.seed for c, r in zip(cfgs, resuming, strict=True) if not r]
        raise ConfigError(
            f"cannot resume this population: seeds {fresh} have no run to resume while the others do; "
            "resume the others alone (--seed K --resume) or start all again with --overwrite"
        )
    if resume and not any(resuming):  # a restartable script's first start: said, so that a wrong --out shows
        log.warning("--resume: no run to resume in %s; starting from step 0", ", ".join(map(str, run_dirs)))
    devices.configure_threads(cfgs[0].threads, cfgs[0].device)
    dev = devices.select_device(cfgs[0].device)
    with contextlib.suppress(Exception):  # a cache is an optimisation: never fail a run over it
        devices.enable_compilation_cache()
    spaces, unsavable = _probe(cfg, env)
    if peer is not None:
        unsavable = peer.unsavable
    if unsavable is not None and not any(resuming):
        log.warning("a resume of this run starts a fresh episode where it stopped: %s", unsavable)
    resume_kind = {"resume": "exact"} if unsavable is None else {"resume": "fresh-episode", "resume_why": unsavable}
    target_entropy = -spaces.act_dim if cfg.target_entropy is None else cfg.target_entropy
    shared: dict[str, Any] = {
        "spaces": spaces.to_dict(),
        "device": str(dev),
        **resume_kind,  # whether a resume goes on with the interrupted episode (docs/reliability.md)
    }
    if len(seeds) > 1:
        shared["population"] = seeds  # trained together, in one process
    for c, run_dir, resumed in zip(cfgs, run_dirs, resuming, strict=True):
        if overwrite:
            runs.clear_run_dir(run_dir)
        run_dir.mkdir(parents=True, exist_ok=True)
        if not resumed:
            derived = {"target_entropy": target_entropy, "polyak": c.polyak, **shared}
            runs.atomic_write_json(run_dir / "config.json", runs.provenance(c, derived))
    if peer is not None:
        for c, run_dir, resumed in zip(cfgs, run_dirs, resuming, strict=True):
            peer.train(c, run_dir, resumed)
        return run_dirs
    import jax

    with jax.default_device(dev):
        trainer = Trainer(cfgs, run_dirs, resume=resuming[0], progress=progress, env=env, callbacks=callbacks)
        with deferred_signals(trainer):
            trainer.run()
    return run_dirs


def _check_population(cfg: Config, seeds: list[int], env: EnvFactory | gym.Env | None) -> None:
    """ConfigError for seeds that are not one or more distinct ones, or an env that cannot serve them."""
    if not seeds or len(set(seeds)) != len(seeds):
        raise ConfigError(f"seeds={seeds} is invalid: give one or more distinct seeds")
    if cfg.env_processes and env is not None:
        check_sendable(env)
    if isinstance(env, gym.Env) and len(seeds) > 1:
        raise ConfigError(
            f"env={env!r} is invalid for {len(seeds)} seeds: one instance cannot serve several; pass a factory"
        )


def _probe(cfg: Config, env: EnvFactory | gym.Env | None) -> tuple[Spaces, str | None]:
    """The task's spaces, checked before anything is written, and why its state cannot be saved (None: it can)."""
    if env is None or not isinstance(env, gym.Env):
        probe, spaces = make_env(cfg.env if env is None else env)
        unsavable = env_state.unsavable(probe)
        probe.close()
        return spaces, unsavable
    return check_spaces(cfg.env, env), env_state.unsavable(env)
