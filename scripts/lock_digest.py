"""Print the sha256 of what the locks are made from: pyproject.toml's requirements and locks/records.txt.

scripts/lock.sh writes it into each lock's header, and tests/test_lock.py recomputes it, so that a change to
the requirements without a new lock fails the tests.
"""

import hashlib
import json
import sys
import tomllib
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


def requirements(root: Path = ROOT) -> dict[str, Any]:
    """The parts of pyproject.toml a lock depends on, and the record pins, as one plain value."""
    pyproject = tomllib.loads((root / "pyproject.toml").read_text())
    project = pyproject["project"]
    return {
        "requires-python": project["requires-python"],
        "dependencies": project["dependencies"],
        "optional-dependencies": project["optional-dependencies"],
        "build-system": pyproject["build-system"]["requires"],
        "records": (root / "locks" / "records.txt").read_text(),
    }


def digest(root: Path = ROOT) -> str:
    return hashlib.sha256(json.dumps(requirements(root), sort_keys=True).encode()).hexdigest()


if __name__ == "__main__":
    sys.stdout.write(digest() + "\n")
