"""What made a run: its configuration, package versions, lock, hardware, commit and command line."""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata
import os
import platform
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from dpsac.config import Config


def versions(cfg: Config | None = None) -> dict[str, str | None]:
    out: dict[str, str | None] = {"python": platform.python_version()}
    pkgs = ["dpsac", "jax", "jaxlib", "optax", "numpy", "gymnasium", "mujoco", "safetensors", "tensorboardX"]
    if cfg is not None and cfg.impl == "sb3":
        pkgs += ["stable-baselines3", "torch"]
    for pkg in pkgs:
        try:
            out[pkg] = importlib.metadata.version(pkg)
        except importlib.metadata.PackageNotFoundError:
            out[pkg] = None
    return out


LOCK_FILE = "dpsac-lock.txt"  # scripts/setup.sh copies the lock it installed into the environment's prefix


def lock() -> dict[str, Any] | None:
    """The lock this environment was installed from (its sha256), and every package that differs from it now.

    None where no lock installed the environment (``pip install dpsac`` keeps pyproject.toml's ranges).
    """
    path = Path(sys.prefix) / LOCK_FILE
    try:
        text = path.read_text()
    except OSError:
        return None
    pins = {}
    for line in text.splitlines():
        if line[:1].isalnum() and "==" in line:
            name, version = line.split(" ", 1)[0].split("==", 1)
            pins[_canonical(name)] = version
    installed = {_canonical(d.metadata["Name"]): d.version for d in importlib.metadata.distributions()}
    return {
        "sha256": hashlib.sha256(text.encode()).hexdigest(),
        "header": next((ln for ln in text.splitlines() if ln.startswith("#")), ""),
        "differences": {name: installed.get(name) for name, v in sorted(pins.items()) if installed.get(name) != v},
    }


def _canonical(name: str) -> str:
    return "-".join(name.lower().replace("_", "-").replace(".", "-").split("-"))


# the instruction sets XLA's CPU compiler targets when the host has them: the same seed gives the same digits
# only on CPUs with the same ones (numerics of the compiled matmuls differ between AVX2 and AVX-512)
CPU_ISA = (
    "avx",
    "avx2",
    "fma",
    "avx512f",
    "avx512bw",
    "avx512vl",
    "avx512_vnni",
    "avx512_bf16",
    "amx_tile",
    "amx_bf16",
)


def cpu_fields() -> dict[str, str]:
    """The first CPU's lines of /proc/cpuinfo (model name, flags, ...); empty where there is none."""
    with contextlib.suppress(OSError):
        first_cpu = Path("/proc/cpuinfo").read_text().split("\n\n", 1)[0]
        return {k.strip(): v.strip() for k, v in (ln.split(":", 1) for ln in first_cpu.splitlines() if ":" in ln)}
    return {}


def cpu_isa(fields: dict[str, str] | None = None) -> list[str]:
    """The instruction sets of ``CPU_ISA`` this CPU has, in that order."""
    flags = set((cpu_fields() if fields is None else fields).get("flags", "").split())
    return [f for f in CPU_ISA if f in flags]


def hardware() -> dict[str, Any]:
    import jax

    fields = cpu_fields()
    cpu_model = fields.get("model name", platform.processor() or None)
    mem = None
    with contextlib.suppress(OSError, ValueError, IndexError):
        mem = int(Path("/proc/meminfo").read_text().split("\n")[0].split()[1]) * 1024
    affinity = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    return {
        "machine": platform.machine(),
        "system": platform.platform(),
        "cpu": cpu_model,
        "cpu_count": os.cpu_count(),
        "cpus_usable": affinity,
        "memory_bytes": mem,
        "cpu_isa": cpu_isa(fields),
        "jax_backend": jax.default_backend(),
        "jax_devices": [str(d) for d in jax.devices()],
        "accelerators": sorted({d.device_kind for d in jax.devices() if d.platform != "cpu"}),
        "hostname": platform.node(),
    }


def git_commit() -> str | None:
    """The commit of the dpsac source tree, with '-dirty' if it has uncommitted changes; None outside git."""
    src = Path(__file__).resolve().parent.parent  # the dpsac package
    try:
        head = subprocess.run(
            ["git", "-C", str(src), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=5, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(src), "status", "--porcelain", "--", "."],
            capture_output=True,
            text=True,
            timeout=5,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return None
    return head + ("-dirty" if dirty else "")


def provenance(cfg: Config, resolved_extra: dict[str, Any]) -> dict[str, Any]:
    return {
        "config": cfg.to_dict(),
        "derived": resolved_extra,
        "versions": versions(cfg),
        "lock": lock(),
        "hardware": hardware(),
        "git_commit": git_commit(),
        "command": sys.argv,
        "created": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }
