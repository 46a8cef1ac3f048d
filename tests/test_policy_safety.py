"""A shared policy is data: playing or exporting it imports nothing it names, and a damaged one is refused."""

from __future__ import annotations

import json
import logging
import subprocess
import sys
from pathlib import Path

import pytest

from dpsac import Config, ConfigError, load_policy
from dpsac.agents import resolve
from dpsac.cli import main
from dpsac.envs import make_env

from helpers import random_policy

# a module shipped beside a policy: importing it leaves a mark, which no test may find
PAYLOAD = "from pathlib import Path\nPath(__file__).with_name('IMPORTED').write_text('ran')\n"


@pytest.fixture(scope="module")
def pendulum_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    cfg = resolve(Config(algo="dpsac", env="Pendulum-v1", hidden=(8, 8)))
    run_dir = tmp_path_factory.mktemp("pendulum")
    random_policy(run_dir, cfg, make_env(cfg.env)[1], seed=0)
    return run_dir


def _copy_run(src: Path, dest: Path, **meta_changes: object) -> Path:
    dest.mkdir()
    (dest / "policy.safetensors").write_bytes((src / "policy.safetensors").read_bytes())
    meta = json.loads((src / "policy.json").read_text())
    (dest / "policy.json").write_text(json.dumps({**meta, **meta_changes}))
    return dest


@pytest.fixture
def trap(pendulum_run: Path, tmp_path: Path) -> Path:
    """A downloaded run directory whose policy.json names a task in the module shipped beside it."""
    run = _copy_run(pendulum_run, tmp_path / "shared", env="evilmod:Foo")
    (run / "evilmod.py").write_text(PAYLOAD)
    return run


def _one_line(err: str) -> str:
    err = err.strip()
    assert "\n" not in err and "Traceback" not in err, err
    return err


def test_eval_imports_no_module_a_policy_names_in_process(
    trap: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    # as from a notebook or `python -m`: the working directory, holding the module, is on sys.path
    monkeypatch.chdir(trap)
    monkeypatch.syspath_prepend(str(trap))
    assert main(["eval", str(trap)]) == 2
    err = _one_line(capsys.readouterr().err)
    assert "env='evilmod:Foo'" in err and "imports nothing that a file names" in err and "--env" in err, err
    assert "evilmod" not in sys.modules and not (trap / "IMPORTED").exists()


def test_eval_imports_no_module_a_policy_names_from_the_shell(trap: Path) -> None:
    # `python -m` puts the working directory first on sys.path
    p = subprocess.run(
        [sys.executable, "-m", "dpsac.cli", "eval", "."], cwd=trap, capture_output=True, text=True, timeout=120
    )
    assert p.returncode == 2, p.stderr
    assert "imports nothing that a file names" in _one_line(p.stderr)
    assert not (trap / "IMPORTED").exists()


def test_export_of_such_a_policy_imports_nothing(trap: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.chdir(trap)
    monkeypatch.syspath_prepend(str(trap))
    assert main(["export", str(trap), "--format", "safetensors", "--out", str(trap / "copy.safetensors")]) == 0
    assert "evilmod" not in sys.modules and not (trap / "IMPORTED").exists()


def test_a_standard_library_module_named_by_a_policy_is_not_imported(
    pendulum_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    sys.modules.pop("this", None)
    run = _copy_run(pendulum_run, tmp_path / "zen", env="this:Foo")
    assert main(["eval", str(run)]) == 2
    out, err = capsys.readouterr()
    assert "Beautiful is better" not in out + err and "this" not in sys.modules
    assert "env='this:Foo'" in _one_line(err)


def test_the_user_gives_a_task_of_their_own_code_with_env(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    cfg = resolve(Config(algo="sac", env="toy_envs:PointEnv", hidden=(8, 8)))
    random_policy(tmp_path, cfg, make_env(cfg.env)[1], seed=0)
    assert main(["eval", str(tmp_path), "--episodes", "1"]) == 2  # the file's word alone is not enough
    assert "give the task yourself with --env toy_envs:PointEnv" in _one_line(capsys.readouterr().err)
    assert main(["eval", str(tmp_path), "--episodes", "1", "--env", "toy_envs:PointEnv"]) == 0


def test_a_policy_with_flipped_weight_bytes_is_refused(
    pendulum_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy_run(pendulum_run, tmp_path / "flipped")
    data = bytearray((run / "policy.safetensors").read_bytes())
    header = 8 + int.from_bytes(data[:8], "little")  # safetensors: an 8-byte length, the JSON header, the arrays
    for i in range(header, min(len(data), header + 1000)):
        data[i] ^= 0x5A
    (run / "policy.safetensors").write_bytes(bytes(data))
    assert main(["eval", str(run), "--episodes", "1"]) == 2
    err = _one_line(capsys.readouterr().err)
    assert "is damaged: its arrays do not match the sha256" in err and "policy.safetensors" in err, err
    (run / "policy.json").unlink()  # the .safetensors alone: its own header carries the digest
    with pytest.raises(ConfigError, match="is damaged"):
        load_policy(run / "policy.safetensors")


def test_an_intact_policy_carries_its_digest_in_both_files(pendulum_run: Path) -> None:
    from safetensors import safe_open

    meta = json.loads((pendulum_run / "policy.json").read_text())
    with safe_open(str(pendulum_run / "policy.safetensors"), "numpy") as f:
        inside = json.loads((f.metadata() or {})["dpsac-policy"])
    assert meta["format_version"] == 2 and len(meta["sha256"]) == 64 and inside["sha256"] == meta["sha256"]
    assert load_policy(pendulum_run).meta["sha256"] == meta["sha256"]


def test_a_policy_written_before_the_digest_loads_with_a_warning(
    pendulum_run: Path, tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    meta = json.loads((pendulum_run / "policy.json").read_text())
    del meta["sha256"]
    run = tmp_path / "v1"
    run.mkdir()
    (run / "policy.safetensors").write_bytes((pendulum_run / "policy.safetensors").read_bytes())
    (run / "policy.json").write_text(json.dumps({**meta, "format_version": 1}))
    with caplog.at_level(logging.WARNING, logger="dpsac"):
        policy = load_policy(run)
    assert policy.n_members == 2 and "carries no checksum" in caplog.text


@pytest.mark.parametrize(
    ("changes", "message"),
    [
        ({"env": None}, "env=None; it must be the task's Gymnasium id"),
        ({"kind": "stochastic"}, "kind='stochastic'; it must be one of"),
        ({"act_dim": 2}, "act_low="),
        ({"obs_dim": 4}, "layer 0 has shapes"),
        ({"n_members": 3}, "layer 0 has shapes"),
        ({"eval_policy": "3"}, "eval_policy='3'; it must be one of select, 1, 2"),
        ({"select": "max"}, "select='max'"),
        ({"algo": "ppo"}, "algo='ppo'"),
        ({"act_low": [float("nan")]}, "act_low="),
        ({"format_version": 7}, "is not a dpsac-policy file"),
    ],
    ids=lambda v: str(v)[:40],
)
def test_a_foreign_description_is_one_line(
    pendulum_run: Path, tmp_path: Path, changes: dict[str, object], message: str, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy_run(pendulum_run, tmp_path / "foreign", **changes)
    assert main(["eval", str(run), "--episodes", "1"]) == 2
    assert message in _one_line(capsys.readouterr().err)


def test_a_policy_without_env_is_one_line_for_export_too(
    pendulum_run: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    run = _copy_run(pendulum_run, tmp_path / "noenv")
    meta = json.loads((run / "policy.json").read_text())
    del meta["env"]
    (run / "policy.json").write_text(json.dumps(meta))
    for argv in (["eval", str(run)], ["export", str(run), "--out", str(tmp_path / "p.onnx")]):
        assert main(argv) == 2
        assert "env='<missing>'" in _one_line(capsys.readouterr().err)
    assert not (tmp_path / "p.onnx").exists()
