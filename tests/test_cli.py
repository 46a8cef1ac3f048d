"""The command line: help, flags generated from the config, and one clear line for each bad input."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

from dpsac.cli import build_parser, config_from_args, main
from dpsac.config import Config


def test_help_documents_every_flag_with_default_and_source(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["train", "--help"])
    assert e.value.code == 0
    text = " ".join(capsys.readouterr().out.split())  # undo the line wrapping
    for flag in [
        "--algo",
        "--env",
        "--seed",
        "--total-steps",
        "--eval-every",
        "--eval-episodes",
        "--exploration-steps",
        "--out",
        "--device",
        "--threads",
        "--select",
        "--select-scope",
        "--n-policies",
        "--alpha-per-policy",
        "--eval-policy",
        "--actor-lr",
        "--critic-lr",
        "--alpha-lr",
        "--gamma",
        "--buffer-size",
        "--hidden",
        "--batch-size",
        "--tau",
        "--target-update-interval",
        "--updates-per-step",
        "--reward-scale",
        "--init-alpha",
        "--target-entropy",
        "--resume",
        "--overwrite",
        "--policy-noise",
        "--noise-clip",
        "--policy-delay",
        "--exploration-noise",
    ]:
        assert flag in text, flag
    assert "default: 0.0003; from Table 1" in text
    assert "SPEC A1" in text and "SPEC A2" in text


def test_flags_become_a_config() -> None:
    ns = build_parser().parse_args(
        [
            "train",
            "--algo",
            "sac",
            "--env",
            "HalfCheetah-v5",
            "--seed",
            "3",
            "--hidden",
            "64",
            "64",
            "--tau",
            "0.01",
            "--no-autotune",
            "--select",
            "max-logp",
            "--select-scope",
            "batch",
            "--alpha-per-policy",
        ]
    )
    cfg = config_from_args(ns)
    assert cfg == Config(
        algo="sac",
        env="HalfCheetah-v5",
        seed=3,
        hidden=(64, 64),
        tau=0.01,
        autotune=False,
        select="max-logp",
        select_scope="batch",
        alpha_per_policy=True,
    )


BAD_INPUTS = [
    (["--env", "NoSuchTask-v0"], "env='NoSuchTask-v0'"),
    (["--env", "CartPole-v1"], "continuous Box action space"),
    (["--env", "no_such_module:Thing"], "cannot import module"),
    (["--actor-lr", "-0.001"], "actor_lr=-0.001"),
    (["--critic-lr", "0"], "critic_lr=0.0"),
    (["--batch-size", "0"], "batch_size=0"),
    (["--batch-size", "-5"], "batch_size=-5"),
    (["--tau", "0"], "tau=0.0 is invalid: must be in (0, 1]"),
    (["--tau", "1.5"], "tau=1.5 is invalid: must be in (0, 1]"),
    (["--batch-size", "512", "--buffer-size", "100"], "batch_size=512 is invalid: must be at most buffer_size (100)"),
    (["--device", "cuda"], "device='cuda' is invalid: JAX sees no GPU"),
    (["--algo", "sac", "--n-policies", "2"], "n_policies=2"),
    (["--gamma", "1.5"], "gamma=1.5"),
    (["--total-steps", "0"], "total_steps=0"),
    (["--eval-policy", "2", "--algo", "sac"], "eval_policy='2'"),
]


@pytest.mark.parametrize(("args", "message"), BAD_INPUTS, ids=[" ".join(a) for a, _ in BAD_INPUTS])
def test_bad_input_is_one_clear_line_and_writes_nothing(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "runs"
    rc = main(["train", "--out", str(out), "--total-steps", "100", *args])
    err = capsys.readouterr().err.strip()
    assert rc == 2
    assert err.startswith("dpsac: error: ") and "\n" not in err, err
    assert message in err, err
    assert not out.exists()


def test_unwritable_out(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    blocker = tmp_path / "a-file"
    blocker.write_text("not a directory")
    rc = main(["train", "--out", str(blocker / "runs"), "--total-steps", "100"])
    err = capsys.readouterr().err.strip()
    assert rc == 2 and "is not a writable directory" in err and "\n" not in err


def test_argparse_type_errors_exit_2() -> None:
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["train", "--batch-size", "many"])
    assert e.value.code == 2
    with pytest.raises(SystemExit) as e:
        build_parser().parse_args(["train", "--algo", "ppo"])
    assert e.value.code == 2


def test_eval_of_a_directory_without_a_policy(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["eval", str(tmp_path)]) == 2
    assert "holds no policy.json" in capsys.readouterr().err
    assert main(["eval", str(tmp_path / "missing")]) == 2


def test_the_installed_command_exits_2_with_one_line(tmp_path: Path) -> None:
    proc = subprocess.run(
        [sys.executable, "-m", "dpsac.cli", "train", "--tau", "2", "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.strip() == "dpsac: error: tau=2.0 is invalid: must be in (0, 1]"
    assert not (tmp_path / "r").exists()
    version = subprocess.run([sys.executable, "-m", "dpsac.cli", "--version"], capture_output=True, text=True)
    assert version.stdout.startswith("dpsac ")


@pytest.mark.skipif(not hasattr(os, "sched_getaffinity"), reason="CPU affinity is Linux's")
def test_one_thread_confines_the_process_to_one_core() -> None:
    # XLA's own flag does not keep a matmul on one core (JAX 0.10), so the process itself is confined
    code = "import os; from dpsac.device import configure_threads; "
    code += "configure_threads(1); print(len(os.sched_getaffinity(0)), os.environ.get('XLA_FLAGS', ''))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split()
    assert out[0] == "1" and "--xla_cpu_multi_thread_eigen=false" in out[1:]
