"""The bad-input matrix: every command, each bad value one clear line, exit code 2, nothing written."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest

from dpsac import Config
from dpsac.agents import resolve
from dpsac.cli import main
from dpsac.envs import make_env

from helpers import random_policy


@pytest.fixture(scope="module")
def toy_run(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A run of a 1-dimensional task with its final policy (initial weights: what is checked here is the files,
    not the training, which would spend seconds compiling), a policy that cannot drive Hopper."""
    cfg = resolve(Config(algo="sac", env="toy_envs:PointEnv", hidden=(8, 8)))
    run_dir = tmp_path_factory.mktemp("toy")
    random_policy(run_dir, cfg, make_env(cfg.env)[1], seed=0)
    return run_dir


def _foreign_policy(tmp: Path, run: Path) -> str:
    """A policy file pair whose policy.json claims Hopper-v5 but whose shapes are the toy task's."""
    d = tmp / "foreign"
    d.mkdir()
    shutil.copy(run / "policy.safetensors", d / "policy.safetensors")
    meta = json.loads((run / "policy.json").read_text())
    (d / "policy.json").write_text(json.dumps({**meta, "env": "Hopper-v5"}))
    return str(d)


def _corrupt_policy(tmp: Path, run: Path) -> str:
    d = tmp / "corrupt"
    d.mkdir()
    shutil.copy(run / "policy.safetensors", d / "policy.safetensors")
    (d / "policy.json").write_text('{"format": "dpsac-pol')
    return str(d)


def _config(tmp: Path, run: Path, text: str, name: str) -> str:
    """A copy of the run whose config.json holds ``text``."""
    d = tmp / name
    shutil.copytree(run, d)
    (d / "config.json").write_text(text)
    return str(d)


def _truncated_config(tmp: Path, run: Path) -> str:
    return _config(tmp, run, '{"config": {"seed": 0, "env"', "truncated-config")


def _config_without_config(tmp: Path, run: Path) -> str:
    return _config(tmp, run, '{"versions": {}}', "no-config")


def _no_env_policy(tmp: Path, run: Path) -> str:
    d = tmp / "no-env"
    shutil.copytree(run, d)
    meta = json.loads((d / "policy.json").read_text())
    del meta["env"]
    (d / "policy.json").write_text(json.dumps(meta))
    return str(d)


def _empty_runs(tmp: Path, run: Path) -> str:
    (tmp / "empty").mkdir()
    return str(tmp / "empty")


def _a_file(tmp: Path, run: Path) -> str:
    (tmp / "a-file").write_text("not a directory")
    return str(tmp / "a-file" / "runs")


TINY_SWEEP = ["--algos", "sac", "--envs", "Hopper-v5", "--seeds", "0"]

# (argv, a piece of the one line the user must see); {out} is a fresh directory, {X} a fixture path
MATRIX: list[tuple[list[str], str]] = [
    # train
    (["train", "--env", "NoSuchTask-v0"], "env='NoSuchTask-v0' is invalid: not a registered Gymnasium id"),
    (["train", "--env", "CartPole-v1"], "continuous Box action space"),
    (["train", "--env", "toy_envs:UnboundedActionEnv"], "action bounds are not finite"),
    (["train", "--env", "toy_envs:MatrixActionEnv"], "must be one-dimensional"),
    (["train", "--env", "no_such_module:Thing"], "cannot import module 'no_such_module'"),
    (["train", "--actor-lr", "-0.001"], "actor_lr=-0.001 is invalid: must be a positive finite number"),
    (["train", "--critic-lr", "0"], "critic_lr=0.0 is invalid"),
    (["train", "--alpha-lr", "nan"], "alpha_lr=nan is invalid"),
    (["train", "--batch-size", "0"], "batch_size=0 is invalid: must be a positive integer"),
    (["train", "--tau", "0"], "tau=0.0 is invalid: must be in (0, 1]"),
    (["train", "--tau", "1.5"], "tau=1.5 is invalid: must be in (0, 1]"),
    (["train", "--gamma", "1.5"], "gamma=1.5 is invalid: must be in [0, 1]"),
    (
        ["train", "--batch-size", "512", "--buffer-size", "100"],
        "batch_size=512 is invalid: must be at most buffer_size",
    ),
    (["train", "--total-steps", "0"], "total_steps=0 is invalid"),
    (["train", "--threads", "0"], "threads=0 is invalid"),
    (["train", "--hidden", "0"], "hidden=[0] is invalid"),
    (["train", "--seed", "-1"], "seed=-1 is invalid"),
    (["train", "--device", "cuda"], "device='cuda' is invalid: JAX sees no GPU"),
    (["train", "--algo", "sac", "--n-policies", "2"], "n_policies=2 is invalid: must be 1 for sac"),
    (["train", "--algo", "sac", "--eval-policy", "2"], "eval_policy='2' is invalid"),
    (["train", "--resume", "--overwrite"], "--resume and --overwrite conflict"),
    (["train", "--out", ""], "out='' is invalid: must be a directory path"),
    (["train", "--algo", "ppo"], "argument --algo: invalid choice: 'ppo'"),
    (["train", "--batch-size", "many"], "argument --batch-size: invalid int value: 'many'"),
    (["train", "--out", "{a_file}"], "is not a writable directory"),
    (["train", "--seeds", "1", "1"], "seeds=[1, 1] is invalid: give one or more distinct seeds"),
    (["train", "--seed", "0", "--seeds", "1", "2"], "--seed 0 and --seeds 1 2 conflict"),
    (["train", "--impl", "sb3", "--algo", "dpsac"], "impl=sb3 is invalid with algo='dpsac': Stable-Baselines3 has"),
    (["train", "--impl", "sb3", "--algo", "sac", "--critic-lr", "0.001"], "uses one learning rate for all of them"),
    (["train", "--impl", "sb3", "--algo", "td3", "--reward-scale", "5"], "reward_scale=5.0: Stable-Baselines3 has"),
    (["train", "--impl", "stable"], "argument --impl: invalid choice: 'stable'"),
    (["train", "--bias-episodes", "-1"], "bias_episodes=-1 is invalid: must be a non-negative integer"),
    (["train", "--impl", "sb3", "--algo", "sac", "--bias-episodes", "2"], "the bias diagnostic reads dpsac's critics"),
    (["train", "--impl", "sb3", "--algo", "sac", "--target-update-interval", "2"], "updates its targets every step"),
    # eval
    (["eval", "{missing}"], "is invalid: not a directory"),
    (["eval", "{empty_runs}"], "holds no policy.json + policy.safetensors"),
    (["eval", "{toy_run}", "--episodes", "0"], "episodes=0 is invalid: must be a positive integer"),
    (["eval", "{foreign_policy}"], "does not fit Hopper-v5"),
    (["eval", "{corrupt_policy}"], "is not a readable dpsac policy"),
    (["eval", "{toy_run}"], "a task made by importing the module 'toy_envs'; dpsac imports nothing that a file"),
    (["eval", "{toy_run}", "--env", "toy_envs:PointEnv", "--seed", "-1"], "seed=-1 is invalid: must be an integer"),
    (["eval", "{truncated_config}", "--env", "toy_envs:PointEnv"], "config.json' is damaged (JSONDecodeError"),
    (["eval", "{config_without_config}", "--env", "toy_envs:PointEnv"], "config.json' is damaged (KeyError"),
    (["eval", "{no_env_policy}"], "env='<missing>'; it must be the task's Gymnasium id"),
    # export
    (["export", "{no_env_policy}", "--out", "{missing}.onnx"], "env='<missing>'; it must be the task's Gymnasium id"),
    (["export", "{missing}", "--out", "{missing}.onnx"], "missing' does not exist: give a run directory or a policy"),
    # sweep
    (["sweep", *TINY_SWEEP, "--set", "nosuchkey=1"], "unknown configuration key 'nosuchkey'"),
    (["sweep", *TINY_SWEEP, "--set", "batch_size=many"], "batch_size='many' is invalid: must be an integer"),
    (["sweep", *TINY_SWEEP, "--set", "seed=3"], "seed is set by the sweep's --seeds"),
    (["sweep", *TINY_SWEEP, "--workers", "0"], "workers=0 is invalid: must be a positive integer"),
    (
        ["sweep", *TINY_SWEEP, "--dry-run", "--variants", "x=tau=9"],
        "variant 'x': tau=9.0 is invalid: must be in (0, 1]",
    ),
    (["sweep", *TINY_SWEEP, "--dry-run", "--variants", "x=hidden=0"], "variant 'x': hidden=[0] is invalid"),
    (["sweep", *TINY_SWEEP, "--population", "0"], "population=0 is invalid: must be a positive integer"),
    (["sweep", "--algos", "sac", "--envs", "Hopper-v5", "--seeds", "-1"], "seed=-1 is invalid"),
    (["sweep", "--algos", "ppo", "--envs", "Hopper-v5", "--seeds", "0"], "invalid choice: 'ppo'"),
    (["sweep", "--status", "{missing}"], "is not a directory"),
    (["sweep", *TINY_SWEEP, "--impls", "sb3", "sb3"], "impls repeats sb3: give each once"),
    (["sweep", "--algos", "dpsac", "--envs", "Hopper-v5", "--seeds", "0", "--impls", "sb3"], "impl=sb3 is invalid"),
    (["sweep", *TINY_SWEEP, "--set", "impl=sb3"], "impl is set by the sweep's --impls"),
    (["sweep", *TINY_SWEEP, "--backend", "slurm", "--slurm-time", "soon"], "slurm_time='soon' is invalid"),
    (["sweep", *TINY_SWEEP, "--backend", "slurm", "--slurm-mem", "lots"], "slurm_mem='lots' is invalid"),
    (["sweep", *TINY_SWEEP, "--backend", "slurm", "--slurm-array-parallelism", "0"], "slurm_array_parallelism=0"),
    (["sweep", *TINY_SWEEP, "--backend", "slurm", "--slurm-option", "qos"], "--slurm-option 'qos' is invalid"),
    (["sweep", *TINY_SWEEP, "--backend", "slurm", "--gpus-per-run", "0.5"], "must be a whole number of GPUs"),
    (["sweep", *TINY_SWEEP, "--wait"], "the --slurm-* options and --wait are for --backend slurm"),
    (["report", "{empty_runs}", "--compare", "sac"], "--compare 'sac' is invalid: must be A:B"),
    (["sweep", "--algos", "sac", "--envs", "NoSuch-v0", "--seeds", "0"], "env='NoSuch-v0' is invalid"),
    (["sweep", "--algos", "sac", "--envs", "Hopper-v5", "CartPole-v1", "--seeds", "0"], "continuous Box action"),
    # bench
    (["bench", "--population", "0"], "argument --population: '0' is invalid: must be an integer >= 1"),
    (["bench", "--pop-steps", "-5"], "argument --pop-steps: '-5' is invalid: must be an integer >= 1"),
    (["bench", "--rounds", "0"], "argument --rounds: '0' is invalid: must be an integer >= 1"),
    (["bench", "--env", "NoSuch-v0"], "env='NoSuch-v0' is invalid"),
    (["bench", "--env", "CartPole-v1"], "continuous Box action"),
    # report
    (["report", "{missing}"], "is invalid: not a directory"),
    (["report", "{empty_runs}"], "holds no run directories"),
    (["report", "{empty_runs}", "--budgets", "abc"], "argument --budgets: invalid int value: 'abc'"),
]

FIXTURES = {
    "a_file": _a_file,
    "foreign_policy": _foreign_policy,
    "corrupt_policy": _corrupt_policy,
    "truncated_config": _truncated_config,
    "config_without_config": _config_without_config,
    "no_env_policy": _no_env_policy,
    "empty_runs": _empty_runs,
}


def _tree(root: Path) -> dict[str, bytes]:
    return {str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.mark.parametrize(("argv", "message"), MATRIX, ids=[" ".join(a) for a, _ in MATRIX])
def test_bad_input(
    argv: list[str], message: str, tmp_path: Path, toy_run: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    work = tmp_path / "work"
    work.mkdir()
    values = {"missing": str(tmp_path / "missing"), "toy_run": str(toy_run)}
    for name, make in FIXTURES.items():
        if any("{" + name + "}" in a for a in argv):
            values[name] = make(work, toy_run)
    args = [a.format(**values) for a in argv]
    out = tmp_path / "out"
    if args[0] in ("train", "sweep") and "--out" not in args and "--status" not in args:
        args += ["--out", str(out)]
    if args[0] == "report":
        args += ["--out", str(out)]
    before, toy_before = _tree(work), _tree(toy_run)
    try:
        rc = main(args)
    except SystemExit as e:  # argparse's own errors
        rc = int(e.code or 0)
    err = capsys.readouterr().err.strip()
    assert rc == 2, err
    assert "\n" not in err and "Traceback" not in err, err
    assert err.startswith("dpsac") and ": error: " in err, err
    assert message in err, err
    assert not out.exists(), f"{out} was written"
    assert _tree(work) == before and _tree(toy_run) == toy_before


def test_the_matrix_is_large() -> None:
    commands = {argv[0] for argv, _ in MATRIX}
    assert len(MATRIX) >= 25 and commands == {"train", "eval", "export", "sweep", "report", "bench"}


@pytest.mark.parametrize("missing", ["submitit", "sbatch"])
def test_slurm_without_its_tools_is_one_line(
    missing: str, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import importlib.util

    if missing == "submitit":
        find_spec = importlib.util.find_spec
        monkeypatch.setattr(
            importlib.util, "find_spec", lambda name, *a: None if name == "submitit" else find_spec(name)
        )
        message = "needs submitit, which is not installed: pip install 'dpsac[slurm]'"
    else:
        monkeypatch.setenv("PATH", str(tmp_path / "empty"))  # no Slurm commands anywhere
        message = "needs Slurm's commands on the PATH; sbatch, squeue, scontrol not found there"
    out = tmp_path / "out"
    assert main(["sweep", *TINY_SWEEP, "--out", str(out), "--backend", "slurm"]) == 2
    err = capsys.readouterr().err.strip()
    assert "\n" not in err and message in err, err
    assert not out.exists()


def test_resume_without_a_run_says_it_starts_afresh(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    # a restartable script passes --resume every time: its first start goes on, and says so in one line
    argv = ["train", "--algo", "td3", "--env", "toy_envs:PointEnv", "--total-steps", "200", "--exploration-steps"]
    argv += ["100", "--eval-every", "200", "--eval-episodes", "1", "--hidden", "8", "8", "--batch-size", "16"]
    assert main([*argv, "--out", str(tmp_path), "--resume", "--no-progress"]) == 0
    err = capsys.readouterr().err
    assert "--resume: no run to resume in" in err and "starting from step 0" in err, err
    assert (tmp_path / "toy_envs_PointEnv" / "td3" / "seed_0" / "policy.json").exists()
