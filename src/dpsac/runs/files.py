"""Atomic files: a write is whole or absent, and a CSV log's rows are appended whole and fsynced.

A write that fails (a full disk, a read-only directory) raises ``WriteError``, one line naming the file and the
free space on its disk, and leaves no temporary file and no torn row behind. ``check_output_file`` and
``check_output_dir`` refuse, before any work, an output that cannot be written at all.
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shutil
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from dpsac.config import ConfigError


class WriteError(OSError):
    """A file could not be written (a full disk, say); its message is one line naming it and the free space."""


def _size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024:
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} TiB"


def _nearest_existing(path: Path) -> Path:
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def free_space(path: Path) -> str:
    """The space left on the disk that holds (or would hold) ``path``, as '8.0 KiB'."""
    try:
        return _size(shutil.disk_usage(_nearest_existing(path)).free)
    except OSError:
        return "unknown"


def write_error(path: Path, e: Exception) -> WriteError:
    """The one line a failed write of ``path`` says: the file, why, and how much space its disk has left."""
    reason = e.strerror if isinstance(e, OSError) and e.strerror else str(e)
    return WriteError(f"could not write {str(path)!r}: {reason} ({free_space(path)} free on its disk)")


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]  # a write may take part of the data (a signal, a nearly full disk)


def fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def atomic_write_bytes(path: Path, data: bytes) -> None:
    """Write to a temporary file beside ``path``, fsync, then rename over it: readers see old or new, never half.

    Raises:
        WriteError: it could not be written; ``path`` is as it was and the temporary file is gone.
    """
    tmp = path.with_name(f".{path.name}.tmp")
    try:
        fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o666)
        try:
            _write_all(fd, data)
            os.fsync(fd)
        finally:
            os.close(fd)
        os.replace(tmp, path)
        fsync_dir(path.parent)
    except OSError as e:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)  # give the space back: a full disk is the usual cause
        raise write_error(path, e) from e


def overwrite_in_place(path: Path, data: bytes) -> None:
    """Write ``data`` over an existing file's own blocks, where a full disk has no room for a new one.

    Not atomic, so only for a last status on the way down; the data goes in one write, padded with spaces (JSON
    allows them) to the old length so that no old byte is left after it, and only where the file's blocks hold
    it. Raises WriteError otherwise.
    """
    try:
        old = os.stat(path)
        if len(data) > old.st_blocks * 512:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))  # it would need a new block
        fd = os.open(path, os.O_WRONLY)
        try:
            _write_all(fd, data + b" " * max(old.st_size - len(data), 0))
            os.fsync(fd)
        finally:
            os.close(fd)
    except OSError as e:
        raise write_error(path, e) from e


def atomic_write_text(path: Path, text: str) -> None:
    # an undecodable byte of a path (os.fsdecode keeps it as a lone surrogate) is shown as \xNN
    atomic_write_bytes(path, text.encode("utf-8", "surrogateescape").decode("utf-8", "backslashreplace").encode())


def atomic_write_json(path: Path, obj: Any) -> None:
    atomic_write_bytes(path, (json.dumps(obj, indent=2, sort_keys=False) + "\n").encode())


def read_json(path: Path) -> Any:
    with open(path) as f:
        return json.load(f)


def _check_name(path: Path, name: str) -> None:
    try:
        os.fsencode(path)
    except UnicodeEncodeError as e:
        why = f"the file system cannot encode its name ({e.reason})"
        raise ConfigError(f"{name}={str(path)!r} is invalid: {why}") from e


def check_output_file(path: Path, name: str) -> None:
    """Refuse, before any work, a file that cannot be written: ConfigError naming ``name`` (the option).

    Its name must be encodable, it must not be a directory, and its directory must exist and be writable.
    """
    _check_name(path, name)
    if path.is_dir():
        raise ConfigError(f"{name}={str(path)!r} is invalid: it is a directory; name the file to write")
    if not path.parent.is_dir():
        raise ConfigError(f"{name}={str(path)!r} is invalid: {str(path.parent)!r} is not a directory")
    if not os.access(path.parent, os.W_OK | os.X_OK):  # EROFS on a read-only mount, for root too
        raise ConfigError(f"{name}={str(path)!r} is invalid: {str(path.parent)!r} is not a writable directory")


def check_output_dir(path: Path, name: str) -> None:
    """Refuse, before any work, a directory that cannot be written into or made: ConfigError naming ``name``.

    Its name must be encodable, and it (or, where missing, the nearest directory above it, which it is made
    in) must be a writable directory.
    """
    _check_name(path, name)
    if path.exists() and not path.is_dir():
        raise ConfigError(f"{name}={str(path)!r} is invalid: not a directory")
    probe = _nearest_existing(path)
    if not probe.is_dir() or not os.access(probe, os.W_OK | os.X_OK):
        raise ConfigError(f"{name}={str(path)!r} is invalid: {str(probe)!r} is not a writable directory")


class CSVLog:
    """An append-only CSV whose every row is one write() followed by fsync, so a kill tears no row.

    A row that cannot be written is taken back (the file is cut to its length before it) and raises WriteError.
    """

    def __init__(self, path: Path, columns: Sequence[str]) -> None:
        self.path = path
        self.columns = list(columns)
        if not path.exists() or path.stat().st_size == 0:
            atomic_write_bytes(path, (",".join(self.columns) + "\n").encode())
        else:
            header = path.open().readline().rstrip("\n").split(",")
            if header != self.columns:
                raise ValueError(f"{path} has columns {header}, expected {self.columns}")
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_APPEND)  # unbuffered: nothing is left to flush at close
        except OSError as e:
            raise write_error(path, e) from e

    def append(self, row: dict[str, Any]) -> None:
        line = ",".join(_fmt(row.get(c, "")) for c in self.columns) + "\n"
        size = os.fstat(self._fd).st_size
        try:
            _write_all(self._fd, line.encode())
            os.fsync(self._fd)
        except OSError as e:
            with contextlib.suppress(OSError):
                os.ftruncate(self._fd, size)  # a torn row would read as a row: take it back
            raise write_error(self.path, e) from e

    def close(self) -> None:
        if self._fd >= 0:
            os.close(self._fd)
            self._fd = -1

    @staticmethod
    def truncate_after(path: Path, step: int) -> None:
        """Keep the header and rows with step <= ``step``; drop a torn last line. Used when resuming.

        The rows kept are the file's first ones, so the file is cut in place: a resume on a nearly full disk
        needs no room for a second copy of its logs.
        """
        if not path.exists():
            return
        text = path.read_text()
        lines = text.split("\n")
        complete = lines[:-1]  # the part after the last newline is empty or a torn row
        if not complete:
            return
        kept = [complete[0]] + [ln for ln in complete[1:] if ln and int(float(ln.split(",", 1)[0])) <= step]
        data = ("\n".join(kept) + "\n").encode()
        if kept != complete[: len(kept)]:  # rows out of step order: written again, whole
            atomic_write_bytes(path, data)
            return
        if len(data) == len(text.encode()):
            return
        try:
            fd = os.open(path, os.O_WRONLY)
            try:
                os.ftruncate(fd, len(data))
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as e:
            raise write_error(path, e) from e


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
