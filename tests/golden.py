"""Golden runs: short real trainings whose every logged number must stay the same while the code is moved.

Each golden run is `dpsac train` on Hopper-v5 for a few thousand steps with evaluations, the bias probe and
checkpoints on. Its eval.csv and progress.csv, less the timing columns, are kept under
tests/golden/<instruction sets>/, since XLA's digits depend on the CPU's instruction sets. On a CPU kind with no
kept records, the reference is made afresh from the source of ``REFERENCE_COMMIT``, on the same machine.

    python tests/golden.py --record      keep this CPU kind's records, made from REFERENCE_COMMIT's source
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tarfile
import tempfile
from io import BytesIO
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
GOLDEN = Path(__file__).resolve().parent / "golden"
# the source the records were made with, before any of the moves they guard
REFERENCE_COMMIT = "4cb06ac149081f6dd0e5a202cc1e2d04a12fe266"
TIMING = ("wall_time", "sps")
COMMON = [
    "--env", "Hopper-v5", "--total-steps", "2000", "--eval-every", "1000", "--eval-episodes", "2",
    "--bias-episodes", "1", "--log-every", "250", "--checkpoint-every", "1000", "--hidden", "64", "64",
    "--batch-size", "64", "--threads", "1",
]  # fmt: skip
RUNS = {
    "sac": ["--algo", "sac", "--seed", "3"],
    "dpsac": ["--algo", "dpsac", "--seed", "3"],
    "td3": ["--algo", "td3", "--seed", "3"],
    "population": ["--algo", "dpsac", "--seeds", "4", "5", "--label", "population"],
}
FILES = ("eval.csv", "progress.csv")


def cpu_kind() -> str:
    """The instruction sets XLA compiles for here, as one folder name (e.g. avx-avx2-fma)."""
    from dpsac.runs.provenance import cpu_isa

    return "-".join(cpu_isa()) or "unknown"


def train(name: str, out: Path, src: Path) -> dict[str, str]:
    """Runs golden run ``name`` with the dpsac found in ``src``; returns {seed_k/file: its text less timing}."""
    env = {**os.environ, "PYTHONPATH": str(src), "JAX_PLATFORMS": "cpu"}
    cmd = [sys.executable, "-m", "dpsac.cli", "train", *COMMON, *RUNS[name], "--out", str(out), "--overwrite", "-q"]
    subprocess.run(cmd, env=env, check=True, capture_output=True, text=True, timeout=600)
    return {
        f"{seed.name}/{file}": strip_timing((seed / file).read_text())
        for seed in sorted((out / "Hopper-v5").glob("*/seed_*"))
        for file in FILES
    }


def strip_timing(csv: str) -> str:
    lines = csv.splitlines()
    header = lines[0].split(",")
    keep = [i for i, col in enumerate(header) if col not in TIMING]
    return "".join(",".join(row.split(",")[i] for i in keep) + "\n" for row in lines)


def reference_source(into: Path) -> Path:
    """REFERENCE_COMMIT's src/ extracted into ``into`` (from git: no checkout of the work tree changes)."""
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", "--format=tar", REFERENCE_COMMIT, "src"], capture_output=True, check=True
    ).stdout
    with tarfile.open(fileobj=BytesIO(archive)) as tar:
        tar.extractall(into, filter="data")
    return into / "src"


def reference(name: str, scratch: Path) -> dict[str, str]:
    """The golden records of run ``name`` for this CPU kind: the kept ones, or else made from the reference."""
    kept = GOLDEN / cpu_kind() / name
    if kept.is_dir():
        return {str(p.relative_to(kept)): p.read_text() for p in sorted(kept.glob("seed_*/*.csv"))}
    src = scratch / "reference" / "src"
    if not src.is_dir():
        reference_source(scratch / "reference")
    return train(name, scratch / "reference-runs" / name, src)


def record() -> None:
    with tempfile.TemporaryDirectory(prefix="dpsac-golden-") as tmp:
        src = reference_source(Path(tmp))
        for name in RUNS:
            for rel, text in train(name, Path(tmp) / "runs" / name, src).items():
                path = GOLDEN / cpu_kind() / name / rel
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(text)
                print(f"golden: {path.relative_to(ROOT)}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--record", action="store_true", help="keep this CPU kind's records")
    if parser.parse_args().record:
        record()
    else:
        parser.print_help()
