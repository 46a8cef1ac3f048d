"""Where JAX runs, on which cores and with how many threads; its compilation cache in a directory dpsac owns.

``configure_threads`` must run before JAX is first imported (XLA reads its flags once);
the command line does that. ``pin_to_cores`` too, so that XLA's threads start on those cores: the one way a
process is pinned, for ``--threads``, a sweep's runs, ``dpsac bench``'s workers and the agents' retrainings.
``select_device`` works at any time.
"""

from __future__ import annotations

import logging
import os
import sys
import tempfile
from collections.abc import Collection
from pathlib import Path
from typing import Any

from dpsac.config import ConfigError, Device

log = logging.getLogger(__name__)


def usable_cores() -> list[int]:
    """The cores this process may run on, in order; every core where the platform has no affinity."""
    if hasattr(os, "sched_getaffinity"):
        return sorted(os.sched_getaffinity(0))
    return list(range(os.cpu_count() or 1))


def pin_to_cores(cores: Collection[int] | None) -> None:
    """Confine this process to ``cores``; with none given, or on a platform without affinity, it stays where it is.

    Linux's affinity is a thread's, inherited by the threads it starts: pin before JAX starts its thread pool.
    """
    if cores and hasattr(os, "sched_setaffinity"):
        os.sched_setaffinity(0, cores)


def configure_threads(threads: int | None, device: Device = "auto") -> None:
    """Set XLA's CPU threading (and skip GPU discovery for --device cpu) before JAX starts.

    N threads, fewer than the cores this process may use: the process is confined to the first N of them,
    since XLA sizes its thread pool by the cores it can run on and has no flag for the count (measured on
    JAX 0.10: ``--xla_cpu_multi_thread_eigen=false`` alone still ran a matmul on both cores of two). For one
    thread that flag is set too, so that XLA does not spread work over threads that share the one core.
    Several runs started by hand with ``threads`` would share the same first cores: ``dpsac sweep`` pins
    each of its runs to its own cores instead (or use ``taskset``).
    """
    if device == "cpu":
        os.environ.setdefault("JAX_PLATFORMS", "cpu")
    if threads is None:
        return
    if "jax" in sys.modules:
        log.warning("threads=%d ignored: JAX was imported before dpsac could configure it", threads)
        return
    if threads == 1:
        flag = "--xla_cpu_multi_thread_eigen=false"
        flags = os.environ.get("XLA_FLAGS", "")
        if flag not in flags:
            os.environ["XLA_FLAGS"] = f"{flags} {flag}".strip()
    usable = usable_cores()
    if threads < len(usable):
        pin_to_cores(usable[:threads])
    for var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[var] = str(threads)


def select_device(device: Device) -> Any:
    """The jax.Device for --device; a GPU asked for where JAX sees none is a ConfigError."""
    import jax

    if device == "cpu":
        return jax.devices("cpu")[0]
    if device == "cuda":
        try:
            return jax.devices("gpu")[0]
        except RuntimeError:
            seen = ", ".join(sorted({d.platform for d in jax.devices()}))
            raise ConfigError(
                f"device='cuda' is invalid: JAX sees no GPU (it sees: {seen}); install jax[cuda12] "
                "(pip install 'dpsac[cuda]') or use --device cpu"
            ) from None
    return jax.devices()[0]


def cache_dir() -> Path:
    """DPSAC_CACHE_DIR, else a per-user directory under the system's temporary directory."""
    env = os.environ.get("DPSAC_CACHE_DIR")
    uid = os.getuid() if hasattr(os, "getuid") else "user"
    return Path(env) if env else Path(tempfile.gettempdir()) / f"dpsac-{uid}"


def compilation_cache_path() -> Path:
    """Where a run's compiled programs are kept, under ``cache_dir()``."""
    return cache_dir() / "jax-compilation-cache"


def enable_compilation_cache() -> None:
    """Persist compiled updates so that a second run of the same shapes skips the compile.

    A cache the caller configured already (JAX_COMPILATION_CACHE_DIR, or jax.config) is left as it is, with
    its own settings."""
    import jax

    if jax.config.jax_compilation_cache_dir:  # type: ignore[attr-defined]
        return
    path = compilation_cache_path()
    path.mkdir(parents=True, exist_ok=True)
    jax.config.update("jax_compilation_cache_dir", str(path))
    jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
