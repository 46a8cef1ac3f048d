"""The locks agree with pyproject.toml, and the environment the tests run in is the lock, package for package."""

from __future__ import annotations

import re
import subprocess
import sys
import tomllib
from pathlib import Path

import pytest
from packaging.requirements import Requirement
from packaging.version import Version

from dpsac import runs

ROOT = Path(__file__).resolve().parent.parent
LOCKS = {"dev.txt": "dev", "cuda.txt": "cuda"}  # each lock and the extra it installs


def canonical(name: str) -> str:
    return re.sub(r"[-_.]+", "-", name).lower()


def pins(lock: Path) -> dict[str, tuple[str, list[str]]]:
    """Each locked package: its version and its hashes."""
    out: dict[str, tuple[str, list[str]]] = {}
    for block in re.split(r"\n(?=[A-Za-z0-9])", lock.read_text()):
        head = block.split(" ", 1)[0].split("\n", 1)[0]
        if "==" not in head:
            continue
        name, version = head.split("==", 1)
        out[canonical(name)] = (version, re.findall(r"--hash=sha256:([0-9a-f]{64})", block))
    return out


def direct_requirements(extra: str) -> list[Requirement]:
    """dpsac's requirements with ``extra``, its extras' own extras followed (dev names dpsac[onnx,...])."""
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    reqs, todo, seen = [Requirement(r) for r in project["dependencies"]], [extra], set()
    while todo:
        name = todo.pop()
        seen.add(name)
        for text in project["optional-dependencies"][name]:
            r = Requirement(text)
            if r.name == "dpsac":
                todo += sorted(r.extras - seen)
            else:
                reqs.append(r)
    return reqs


@pytest.mark.parametrize("lock", sorted(LOCKS))
def test_the_lock_was_made_from_todays_requirements(lock: str) -> None:
    digest = subprocess.run(
        [sys.executable, str(ROOT / "scripts" / "lock_digest.py")], capture_output=True, text=True, check=True
    ).stdout.strip()
    header = (ROOT / "locks" / lock).read_text().splitlines()[:3]
    assert f"# requirements-sha256: {digest}" in header, "pyproject.toml changed since the lock: bash scripts/lock.sh"


@pytest.mark.parametrize("lock", sorted(LOCKS))
def test_every_requirement_is_locked_inside_its_range_with_hashes(lock: str) -> None:
    locked = pins(ROOT / "locks" / lock)
    assert len(locked) > 30
    for name, (_, hashes) in locked.items():
        assert hashes, f"{name} has no hash in locks/{lock}"
    for req in direct_requirements(LOCKS[lock]):
        assert canonical(req.name) in locked, f"{req} is not in locks/{lock}"
        version = locked[canonical(req.name)][0]
        assert req.specifier.contains(Version(version), prereleases=True), f"locks/{lock} has {req.name} {version}"


def test_the_lock_keeps_the_versions_the_committed_records_used() -> None:
    locked = pins(ROOT / "locks" / "dev.txt")
    for line in (ROOT / "locks" / "records.txt").read_text().splitlines():
        if line and not line.startswith("#"):
            name, version = line.split("==")
            assert locked[canonical(name)][0] == version, name


def test_the_tests_run_in_exactly_the_locked_environment() -> None:
    """scripts/setup.sh installed locks/dev.txt and left its copy in the environment; nothing differs from it."""
    lock = runs.lock()
    assert lock is not None, f"{sys.prefix} was not installed by scripts/setup.sh"
    assert (Path(sys.prefix) / runs.LOCK_FILE).read_text() == (ROOT / "locks" / "dev.txt").read_text()
    assert lock["differences"] == {}  # {package: the version installed instead, or None where missing}
