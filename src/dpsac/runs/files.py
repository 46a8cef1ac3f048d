"""Atomic files: a write is whole or absent, and a CSV log's rows are appended whole and fsynced."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, fsync, then rename over it: readers see old or new, never half."""
    tmp = path.with_name(f".{path.name}.tmp")
    with open(tmp, "wb") as f:
        f.write(data)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_dir(path.parent)


def atomic_write_text(path: Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


class CSVLog:
    """An append-only CSV whose every row is one write() followed by fsync, so a kill tears no row."""

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        if not path.exists() or path.stat().st_size == 0:
            atomic_write_bytes(path, (",".join(self.columns) + "\n").encode())
        else:
            header = path.open().readline().rstrip("\n").split(",")
            if header != self.columns:
                raise ValueError(f"{path} has columns {header}, expected {self.columns}")
        self._f = open(path, "a")  # noqa: SIM115 (kept open for the run's life)

    def append(self, row: dict[str, Any]) -> None:
        line = ",".join(_fmt(row.get(c, "")) for c in self.columns) + "\n"
        self._f.write(line)
        self._f.flush()
        os.fsync(self._f.fileno())

    def close(self) -> None:
        self._f.close()

    @staticmethod
    def truncate_after(path: Path, step: int) -> None:
        """Keep the header and rows with step <= ``step``; drop a torn last line. Used when resuming."""
        if not path.exists():
            return
        text = path.read_text()
        lines = text.split("\n")
        complete = lines[:-1]  # the part after the last newline is empty or a torn row
        if not complete:
            return
        kept = [complete[0]] + [ln for ln in complete[1:] if ln and int(float(ln.split(",", 1)[0])) <= step]
        atomic_write_bytes(path, ("\n".join(kept) + "\n").encode())


def _fmt(v: Any) -> str:
    if isinstance(v, float | np.floating):
        return repr(float(v))
    if isinstance(v, list | tuple | np.ndarray):
        return " ".join(_fmt(x) for x in v)  # one CSV cell of space-separated values
    return str(v)


def read_csv(path: Path) -> list[dict[str, str]]:
    lines = [ln for ln in path.read_text().split("\n") if ln]
    header = lines[0].split(",")
    return [dict(zip(header, ln.split(","), strict=True)) for ln in lines[1:]]
