"""A run's record files read back: each is untrusted input, UTF-8 text read as JSON (or CSV, ``dpsac.report.load``)
and never evaluated, and every way one can fail is one line naming it (ConfigError), never a traceback.

Here, below the report and the sweep alike, so that both read status.json by the same checks.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from dpsac.config import ConfigError


def damaged(path: Path, why: str) -> ConfigError:
    return ConfigError(f"{path} is damaged: {why}")


def read_text(path: Path) -> str:
    """A record file's text: dpsac writes UTF-8 without NUL bytes, so any other byte is damage."""
    try:
        data = path.read_bytes()
    except OSError as e:
        raise ConfigError(f"{path} cannot be read: {e.strerror or e}") from None
    if (nul := data.find(b"\0")) >= 0:
        raise damaged(path, f"byte {nul} is NUL")
    try:
        return data.decode("utf-8")
    except UnicodeDecodeError as e:
        raise damaged(path, f"byte {e.start} (0x{data[e.start]:02x}) is not UTF-8 text") from None


def json_value(text: str) -> Any:
    """The JSON value of ``text``; ValueError saying where it is not JSON."""
    try:
        return json.loads(text)
    except json.JSONDecodeError as e:
        raise ValueError(f"not JSON ({e.msg}: line {e.lineno} column {e.colno})") from None
    except RecursionError:
        raise ValueError("not JSON (nested too deeply)") from None


def read_json_file(path: Path) -> Any:
    try:
        return json_value(read_text(path))
    except ValueError as e:
        raise damaged(path, str(e)) from None


# JSON's kinds of value, in words; bool before int, since a bool is an int to Python
KIND_NAMES: dict[type, str] = {
    bool: "true or false",
    int: "an integer",
    float: "a number",
    str: "a string",
    list: "a list",
    dict: "an object",
}


def kind_of(value: Any) -> str:
    return next((name for t, name in KIND_NAMES.items() if isinstance(value, t)), "null")


def json_field(obj: Any, key: str, kind: type, path: Path, *, required: bool = False, where: str = "it") -> Any:
    """``obj[key]`` where it is a ``kind`` (a dotted key goes through nested objects: "config.seed"); None where it
    is absent or null and not ``required``; anything else: ``path`` is damaged. A bool is no int, an int is a
    float. ``where`` names ``obj`` in the message ("line 5")."""
    owner = "its" if where == "it" else f"{where}'s"
    value, walked = obj, ""
    for part in key.split("."):
        if not isinstance(value, dict):
            what = f"{owner} {walked}" if walked else where
            raise damaged(path, f"{what} is {kind_of(value)}, not an object")
        walked = f"{walked}.{part}" if walked else part
        value = value.get(part)
        if value is None:
            if required:
                raise damaged(path, f"{where} has no {key}")
            return None
    if kind is float and isinstance(value, int) and not isinstance(value, bool):
        return float(value)
    if not isinstance(value, kind) or (isinstance(value, bool) and kind is not bool):
        raise damaged(path, f"{owner} {key} is {kind_of(value)}, not {KIND_NAMES[kind]}")
    return value


def json_strings(obj: Any, key: str, path: Path, *, where: str = "it") -> list[str] | None:
    """``obj[key]`` where it is a list of strings, None where absent; anything else: ``path`` is damaged."""
    items = json_field(obj, key, list, path, where=where)
    if items is not None and not all(isinstance(x, str) for x in items):
        owner = "its" if where == "it" else f"{where}'s"
        raise damaged(path, f"{owner} {key} holds {kind_of(next(x for x in items if not isinstance(x, str)))}")
    return items


def read_json_object(path: Path) -> dict[str, Any]:
    obj = read_json_file(path)
    if not isinstance(obj, dict):
        raise damaged(path, f"it is {kind_of(obj)}, not an object")
    return obj


def read_status(path: Path) -> dict[str, Any] | None:
    """A run's status.json, None where it has none; one of another shape is damaged."""
    if not path.exists():
        return None
    d = read_json_object(path)
    json_field(d, "state", str, path, required=True)
    json_field(d, "step", int, path, required=True)
    json_field(d, "total_steps", int, path)
    json_field(d, "train_time_s", float, path)
    json_field(d, "steps_with_updates", int, path)
    json_field(d, "last_eval", float, path)
    json_field(d, "error", str, path)
    return d
