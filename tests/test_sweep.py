"""Sweeps: the grid and its overrides, the status of runs, and real sweeps on Hopper-v5 killed and rerun."""

from __future__ import annotations

import importlib
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

from dpsac import runs as dpsac_runs
from dpsac import sweep
from dpsac.cli import main
from dpsac.config import Config, ConfigError
from dpsac.sweep import records as sweep_records
from dpsac.sweep import unit as sweep_unit

# Tiny but real: Hopper-v5 in MuJoCo, evaluations and checkpoints every 300 steps
TINY = [
    "exploration_steps=200",
    "hidden=32,32",
    "batch_size=64",
    "eval_every=300",
    "eval_episodes=1",
    "checkpoint_every=300",
    "log_every=300",
    "device=cpu",
]


def sweep_cmd(out: Path, *args: str, total_steps: int = 1200) -> list[str]:
    sets = [a for s in [*TINY, f"total_steps={total_steps}"] for a in ("--set", s)]
    return [sys.executable, "-m", "dpsac.cli", "sweep", "--envs", "Hopper-v5", "--out", str(out), *sets, *args]


def eval_steps(run_dir: Path) -> list[int]:
    return [int(line.split(",")[0]) for line in (run_dir / "eval.csv").read_text().splitlines()[1:]]


def state_of(run_dir: Path) -> str | None:
    try:
        return str(json.loads((run_dir / "status.json").read_text())["state"])
    except (OSError, ValueError, KeyError):
        return None


# --- the grid, fast


def test_set_overrides_are_typed_against_config() -> None:
    got = sweep.parse_overrides(
        ["total-steps=1_000", "hidden=64,64", "select=max-logp", "autotune=false", "target_entropy=none", "tau=1e-2"]
    )
    assert got == {
        "total_steps": 1000,
        "hidden": (64, 64),
        "select": "max-logp",
        "autotune": False,
        "target_entropy": None,
        "tau": 0.01,
    }


@pytest.mark.parametrize(
    ("item", "message"),
    [
        ("bogus=1", "unknown configuration key 'bogus'; allowed: "),
        ("total_steps=lots", "total_steps='lots' is invalid: must be an integer"),
        ("select=min", "select='min' is invalid: must be one of min-logp, max-logp"),
        ("autotune=maybe", "autotune='maybe' is invalid: must be true or false"),
        ("hidden=64,x", "hidden='64,x' is invalid: must be integers"),
        ("seed=3", "seed is set by the sweep's --seeds"),
        ("tau", "override 'tau' is invalid: must be key=value"),
    ],
)
def test_bad_overrides_name_the_value(item: str, message: str) -> None:
    with pytest.raises(ConfigError, match="^" + re.escape(message)):
        sweep.parse_overrides([item])


def test_variants_parse_with_commas_inside_values() -> None:
    v = sweep.parse_variant("wide=hidden=64,64,select=max-logp")
    assert v == sweep.Variant("wide", {"hidden": (64, 64), "select": "max-logp"})
    assert sweep.parse_variant("base") == sweep.Variant("base", {})
    with pytest.raises(ConfigError, match="variant 'x': unknown configuration key 'nope'"):
        sweep.parse_variant("x=nope=1")
    with pytest.raises(ConfigError, match=re.escape("variant name '../x' is invalid")):
        sweep.parse_variant("../x=tau=0.1")


def test_a_variant_naming_its_algo_is_an_arm_of_that_algo_alone(tmp_path: Path) -> None:
    v = sweep.parse_variant("maxlogp=algo=dpsac,select=max-logp")
    assert v == sweep.Variant("maxlogp", {"select": "max-logp"}, "dpsac")
    arms = [sweep.parse_variant("sac=algo=sac"), v]
    p = sweep.plan(out=tmp_path, algos=["sac", "dpsac"], envs=["Hopper-v5"], seeds=[0, 1], variants=arms)
    assert [(sweep.run_name(c), c.algo, c.select) for c in p.configs] == [
        ("Hopper-v5/sac/seed_0", "sac", "min-logp"),
        ("Hopper-v5/maxlogp/seed_0", "dpsac", "max-logp"),
        ("Hopper-v5/sac/seed_1", "sac", "min-logp"),
        ("Hopper-v5/maxlogp/seed_1", "dpsac", "max-logp"),
    ]
    with pytest.raises(ConfigError, match=re.escape("variant 'x': algo='td3' is invalid: must be one of --algos")):
        sweep.plan(
            out=tmp_path, algos=["sac"], envs=["Hopper-v5"], seeds=[0], variants=[sweep.parse_variant("x=algo=td3")]
        )
    with pytest.raises(ConfigError, match="variant 'x' names algo 2 times"):
        sweep.parse_variant("x=algo=sac,algo=td3")


def test_plan_is_seed_major_with_labels_and_one_thread(tmp_path: Path) -> None:
    p = sweep.plan(out=tmp_path, algos=["sac", "td3"], envs=["Hopper-v5"], seeds=[0, 1], overrides={"tau": 0.01})
    assert [sweep.run_name(c) for c in p.configs] == [
        "Hopper-v5/sac/seed_0",
        "Hopper-v5/td3/seed_0",
        "Hopper-v5/sac/seed_1",
        "Hopper-v5/td3/seed_1",
    ]
    assert all(c.threads == 1 and c.tau == 0.01 and c.out == str(tmp_path) for c in p.configs)
    one = sweep.plan(
        out=tmp_path,
        algos=["dpsac"],
        envs=["Hopper-v5"],
        seeds=[0],
        variants=[sweep.parse_variant("min=select=min-logp"), sweep.parse_variant("max=select=max-logp")],
    )
    assert [(sweep.run_name(c), c.select) for c in one.configs] == [
        ("Hopper-v5/min/seed_0", "min-logp"),
        ("Hopper-v5/max/seed_0", "max-logp"),
    ]
    two = sweep.plan(
        out=tmp_path, algos=["dpsac", "sac"], envs=["Hopper-v5"], seeds=[0], variants=[sweep.parse_variant("b")]
    )
    assert [c.label for c in two.configs] == ["dpsac-b", "sac-b"]
    assert not list(tmp_path.iterdir())  # planning writes nothing


def test_paper_preset_is_the_papers_grid_with_table1_settings(tmp_path: Path) -> None:
    p = sweep.plan(out=tmp_path, preset="paper")
    assert len(p.configs) == 3 * 4 * 5
    assert {c.env for c in p.configs} == {"Ant-v5", "HalfCheetah-v5", "Hopper-v5", "Walker2d-v5"}
    assert {c.seed for c in p.configs} == {0, 1, 2, 3, 4} and {c.algo for c in p.configs} == {"dpsac", "sac", "td3"}
    grid = {"algo", "env", "seed", "out", "threads"}
    defaults = {k: v for k, v in Config().to_dict().items() if k not in grid}
    assert all({k: v for k, v in c.to_dict().items() if k not in grid} == defaults for c in p.configs)
    assert len(sweep.plan(out=tmp_path, preset="paper", envs=["Hopper-v5"]).configs) == 15


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--set", "bogus=1"], "unknown configuration key 'bogus'"),
        (["--set", "tau=5"], "tau=5.0 is invalid: must be in (0, 1]"),
        (["--workers", "0"], "workers=0 is invalid"),
        (["--address", "auto"], "--address and --gpus-per-run are for --backend ray"),
        (["--variants", "a=tau=0.1", "a=tau=0.2"], "variants repeats a"),
        (["--cpus-per-run", "0"], "cpus_per_run=0 is invalid"),
        (["--population", "0"], "population=0 is invalid: must be a positive integer"),
    ],
)
def test_sweep_bad_input_is_one_line_and_writes_nothing(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], args: list[str], message: str
) -> None:
    out = tmp_path / "runs"
    argv = ["sweep", "--algos", "sac", "--envs", "Hopper-v5", "--seeds", "0", "--out", str(out), *args]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("dpsac: error: ") and message in err and err.count("\n") == 1, err
    assert not out.exists()


def test_sweep_needs_a_grid(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["sweep", "--algos", "sac", "--out", str(tmp_path / "runs")]) == 2
    assert "needs --algos, --envs and --seeds (or --preset paper" in capsys.readouterr().err


def test_ray_backend_without_ray_says_how_to_install(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "ray", None)  # what `import ray` meets where Ray is not installed
    argv = ["sweep", "--algos", "sac", "--envs", "Hopper-v5", "--seeds", "0", "--out", str(tmp_path / "r")]
    assert main([*argv, "--backend", "ray"]) == 2
    err = capsys.readouterr().err
    assert err == "dpsac: error: backend='ray' needs Ray, which is not installed: pip install 'dpsac[ray]'\n"
    assert not (tmp_path / "r").exists()


def _write_status(run_dir: Path, state: str, step: int, total: int, last_eval: float | None) -> None:
    run_dir.mkdir(parents=True)
    status = {"state": state, "step": step, "total_steps": total, "last_eval": last_eval}
    (run_dir / "status.json").write_text(json.dumps(status))


def test_status_lists_done_running_interrupted_failed_pending(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    p = sweep.plan(
        out=tmp_path, algos=["sac"], envs=["Hopper-v5"], seeds=[0, 1, 2, 3, 4], overrides={"total_steps": 900}
    )
    sweep_records.update_manifest(p)  # what a sweep writes first: the runs it plans
    root = tmp_path / "Hopper-v5" / "sac"
    _write_status(root / "seed_0", "done", 900, 900, 123.4)
    _write_status(root / "seed_1", "running", 300, 900, 50.0)
    _write_status(root / "seed_2", "running", 600, 900, 60.0)  # killed: nobody holds its lock
    (root / "seed_3").mkdir()
    (root / "seed_3" / "error.txt").write_text("ConfigError: tau=5.0 is invalid: must be in (0, 1]\n\nTraceback...")
    with sweep_records.run_lock(p.records, "Hopper-v5/sac/seed_1") as held:
        assert held
        assert main(["sweep", "--status", str(tmp_path)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [ln.split()[:4] for ln in lines[1:6]] == [
        ["Hopper-v5/sac/seed_0", "done", "900/900", "123.4"],
        ["Hopper-v5/sac/seed_1", "running", "300/900", "50.0"],
        ["Hopper-v5/sac/seed_2", "interrupted", "600/900", "60.0"],
        ["Hopper-v5/sac/seed_3", "failed", "0/900", "-"],
        ["Hopper-v5/sac/seed_4", "pending", "0/900", "-"],
    ]
    assert lines[4].endswith("ConfigError: tau=5.0 is invalid: must be in (0, 1]")
    assert lines[-1] == "5 runs: 1 done, 1 running, 1 interrupted, 1 failed, 1 pending"
    # a dry run says what a sweep would do with each
    assert main(["sweep", "--algos", "sac", "--envs", "Hopper-v5", "--seeds", "0", "2", "4", "--out", str(tmp_path),
                 "--set", "total_steps=900", "--dry-run"]) == 0  # fmt: skip
    assert capsys.readouterr().out.splitlines()[:3] == [
        "Hopper-v5/sac/seed_0: skip (done)",
        "Hopper-v5/sac/seed_2: start again",
        "Hopper-v5/sac/seed_4: start",
    ]


# --- populations: the seeds of one configuration in one worker


def test_populations_group_seeds_of_one_configuration_only(tmp_path: Path) -> None:
    p = sweep.plan(
        out=tmp_path,
        algos=["sac"],
        envs=["Hopper-v5"],
        seeds=[0, 1, 2],
        variants=[sweep.parse_variant("a"), sweep.parse_variant("b=tau=0.01")],
        population=2,
    )
    units = [[sweep.run_name(c) for c in unit] for unit in sweep.populations(p.configs, p.population)]
    assert units == [
        ["Hopper-v5/a/seed_0", "Hopper-v5/a/seed_1"],
        ["Hopper-v5/b/seed_0", "Hopper-v5/b/seed_1"],
        ["Hopper-v5/a/seed_2"],
        ["Hopper-v5/b/seed_2"],
    ]
    assert sweep.populations(p.configs, 1) == [[c] for c in p.configs]  # the default: each run alone
    for bad in (0, -2, True, 1.5):
        with pytest.raises(ConfigError, match=f"^population={bad!r} is invalid: must be a positive integer$"):
            sweep.plan(out=tmp_path, algos=["sac"], envs=["Hopper-v5"], seeds=[0], population=bad)  # type: ignore[arg-type]


def _fake_checkpoints(run_dir: Path, *steps: int) -> None:
    """Checkpoint generations whose metadata is intact (its digest and clock, as a real one's), arrays aside: what
    the sweep reads to group the members by the steps they can resume at."""
    import hashlib

    for name, step in zip(("checkpoint", "checkpoint.prev"), steps, strict=False):
        (run_dir / name).mkdir(parents=True)
        meta = {"step": step, "train_time": 0.0, "compile_s": None}
        digest = hashlib.sha256(json.dumps(meta, sort_keys=True).encode()).hexdigest()
        (run_dir / name / "meta.json").write_text(json.dumps({"meta": meta, "sha256_meta": digest}))


def _population_cfgs(out: Path, seeds: list[int], **overrides: Any) -> list[Config]:
    return [Config(algo="sac", env="Hopper-v5", seed=s, out=str(out), total_steps=900, **overrides) for s in seeds]


def test_a_population_worker_skips_busy_and_done_members_and_splits_resumable_from_fresh(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    train_module = importlib.import_module("dpsac.train")  # dpsac.train is also the function

    cfgs = _population_cfgs(tmp_path, [0, 1, 2, 3, 4, 5])
    dirs = [dpsac_runs.run_dir_for(tmp_path, c) for c in cfgs]
    _fake_checkpoints(dirs[0], 600, 300)
    _fake_checkpoints(dirs[1], 300)  # shares step 300 with seed 0: they resume together
    _fake_checkpoints(dirs[3], 1200, 900)  # shares no step with them: resumes alone
    _write_status(dirs[2], "running", 100, 900, None)  # killed before its first checkpoint: restarts
    _write_status(dirs[4], "done", 900, 900, 1.0)
    calls: list[tuple[list[int], bool, bool]] = []

    def fake_train_population(cfg: Config, seeds: list[int], *, resume: bool, overwrite: bool, **kw: Any) -> None:
        calls.append((list(seeds), resume, overwrite))
        for s in seeds:
            status = {"state": "done", "step": 900, "total_steps": 900, "last_eval": float(s)}
            (tmp_path / "Hopper-v5" / "sac" / f"seed_{s}" / "status.json").write_text(json.dumps(status))

    monkeypatch.setattr(train_module, "train_population", fake_train_population)
    records = tmp_path / sweep.SWEEP_DIR
    log = records / "logs" / "Hopper-v5__sac__seed_0.log"
    with sweep_records.run_lock(records, "Hopper-v5/sac/seed_5") as held:  # another process trains seed 5
        assert held
        outcomes = sweep_unit._train_population_locked(cfgs, records, "s1", None, log)
    assert calls == [([0, 1], True, False), ([3], True, False), ([2], False, True)]
    assert [o.result for o in outcomes] == ["done", "done", "done", "done", "skipped", "busy"]
    assert [o.mode for o in outcomes[:4]] == ["resume", "resume", "restart", "resume"]
    starts = {e["run"]: e for e in sweep.read_events(tmp_path) if e["event"] == "start"}
    assert {k: v["population"] for k, v in starts.items()} == {
        "Hopper-v5/sac/seed_0": [0, 1],
        "Hopper-v5/sac/seed_1": [0, 1],
        "Hopper-v5/sac/seed_2": [2],
        "Hopper-v5/sac/seed_3": [3],
    }
    assert {v["log"] for v in starts.values()} == {"logs/Hopper-v5__sac__seed_0.log"}
    # a member's own log says where its output went
    assert str(log) in (records / "logs" / "Hopper-v5__sac__seed_1.log").read_text()


def test_a_population_records_its_failure_and_divergence_for_each_member(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    train_module = importlib.import_module("dpsac.train")  # dpsac.train is also the function

    records = tmp_path / sweep.SWEEP_DIR
    log = records / "logs" / "Hopper-v5__sac__seed_0.log"
    # tau=5 passes the sweep's type check, not train_population's: every member fails, each with its error file
    outcomes = sweep_unit._train_population_locked(
        _population_cfgs(tmp_path, [0, 1], tau=5.0), records, "s1", None, log
    )
    assert [(o.result, o.error) for o in outcomes] == [
        ("failed", "ConfigError: tau=5.0 is invalid: must be in (0, 1]")
    ] * 2
    for s in (0, 1):
        error = (tmp_path / "Hopper-v5" / "sac" / f"seed_{s}" / "error.txt").read_text()
        assert error.startswith("ConfigError: tau=5.0") and "population of seeds [0, 1]" in error and str(log) in error

    # a DivergenceError: the members that diverged failed (each with its own reason), the other finished
    def diverging(cfg: Config, seeds: list[int], **kw: Any) -> None:
        d2, d3, d4 = (tmp_path / "Hopper-v5" / "sac" / f"seed_{s}" for s in seeds)
        _write_status(d2, "diverged", 400, 900, None)
        _write_status(d3, "done", 900, 900, 2.0)
        _write_status(d4, "diverged", 500, 900, None)
        raise train_module.DivergenceError(
            "; ".join(
                f"run diverged at step {step}: q became non-finite; diagnostics in {d / 'divergence.json'}, last "
                "good checkpoint kept"
                for step, d in ((400, d2), (500, d4))
            )
        )

    monkeypatch.setattr(train_module, "train_population", diverging)
    outcomes = sweep_unit._train_population_locked(_population_cfgs(tmp_path, [2, 3, 4]), records, "s2", None, log)
    assert [o.result for o in outcomes] == ["failed", "done", "failed"]
    error = outcomes[2].error or ""
    assert error.startswith("DivergenceError: run diverged at step 500: q became non-finite; diagnostics in ")
    assert error.endswith("seed_4/divergence.json, last good checkpoint kept"), error
    ends = [
        (e["run"][-6:], e["event"]) for e in sweep.read_events(tmp_path) if e["sweep"] == "s2" and e["event"] != "start"
    ]
    assert ends == [("seed_2", "failed"), ("seed_3", "done"), ("seed_4", "failed")]
    assert (tmp_path / "Hopper-v5" / "sac" / "seed_2" / "error.txt").exists()
    assert not (tmp_path / "Hopper-v5" / "sac" / "seed_3" / "error.txt").exists()

    # a worker that died: each member it had not finished is recorded as crashed
    sweep.log_event(records, "done", sweep="s3", run="Hopper-v5/sac/seed_5", step=900)
    _write_status(tmp_path / "Hopper-v5" / "sac" / "seed_5", "done", 900, 900, 1.0)
    crashed = sweep_unit._record_population_crash(_population_cfgs(tmp_path, [5, 6]), "s3", "signal SIGKILL")
    assert [o.result for o in crashed] == ["done", "failed"]
    error = (tmp_path / "Hopper-v5" / "sac" / "seed_6" / "error.txt").read_text()
    assert error.startswith("WorkerDied: signal SIGKILL") and "logs/Hopper-v5__sac__seed_5.log" in error


# --- real sweeps, slow


def _events(out: Path) -> list[dict[str, Any]]:
    return sweep.read_events(out)


@pytest.mark.slow  # ~15 s on 2 cores, nearly all the population's start (its vmapped init and update compile)
def test_a_population_of_two_seeds_trains_in_one_worker_and_reruns_skip_it(tmp_path: Path) -> None:
    overrides = sweep.parse_overrides([*TINY, "total_steps=300"])
    p = sweep.plan(out=tmp_path, algos=["sac"], envs=["Hopper-v5"], seeds=[0, 1], overrides=overrides, population=2)
    said: list[str] = []
    result = sweep.run(p, workers=1, report=said.append)
    assert result.count("done") == 2 and result.exit_code == 0, result.summary()
    for seed in (0, 1):
        run_dir = tmp_path / "Hopper-v5" / "sac" / f"seed_{seed}"
        status = json.loads((run_dir / "status.json").read_text())
        assert (status["state"], status["step"], status["population"]) == ("done", 300, [0, 1])
        assert eval_steps(run_dir) == [300] and (run_dir / "policy.json").exists()
    starts = [e for e in _events(tmp_path) if e["event"] == "start"]
    assert [e["run"] for e in starts] == ["Hopper-v5/sac/seed_0", "Hopper-v5/sac/seed_1"]
    assert len({e["pid"] for e in starts}) == 1 and all(e["population"] == [0, 1] for e in starts)
    assert any("as one population" in line for line in said)
    again = sweep.run(p, workers=1, report=said.append)
    assert again.count("skipped") == 2 and again.count("done") == 0


@pytest.mark.slow
def test_a_population_resumes_its_members_with_checkpoints_apart_from_the_fresh_ones(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    first = subprocess.run(sweep_cmd(out, "--algos", "sac", "--seeds", "0", total_steps=300), capture_output=True)
    assert first.returncode == 0, first.stdout + first.stderr
    cmd = sweep_cmd(out, "--algos", "sac", "--seeds", "0", "1", "2", "--population", "3", total_steps=600)
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert result.returncode == 0 and "3 trained to the end now" in result.stdout, result.stdout + result.stderr
    starts = [e for e in _events(out) if e["event"] == "start" and e.get("population")]
    assert [(e["run"][-6:], e["mode"], e["population"]) for e in starts] == [
        ("seed_0", "resume", [0]),
        ("seed_1", "fresh", [1, 2]),
        ("seed_2", "fresh", [1, 2]),
    ]
    assert len({e["pid"] for e in starts}) == 1  # one worker, two populations one after the other
    for seed, population in ((0, None), (1, [1, 2]), (2, [1, 2])):
        run_dir = out / "Hopper-v5" / "sac" / f"seed_{seed}"
        status = json.loads((run_dir / "status.json").read_text())
        assert (status["state"], status["step"], status["population"]) == ("done", 600, population)
        assert eval_steps(run_dir) == [300, 600]


@pytest.mark.slow
def test_killed_sweep_reruns_to_completion_without_training_a_run_twice(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    cmd = sweep_cmd(out, "--algos", "sac", "td3", "--seeds", "0", "1", "--workers", "2")
    runs = [out / "Hopper-v5" / a / f"seed_{s}" for s in (0, 1) for a in ("sac", "td3")]
    proc = subprocess.Popen(cmd, start_new_session=True, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    try:
        # kill it when one run is done and another is part-way, past a checkpoint
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline:
            states = [state_of(r) for r in runs]
            part_way = [
                r for r, st in zip(runs, states, strict=True) if st == "running" and (r / "checkpoint").exists()
            ]
            if "done" in states and part_way:
                break
            assert proc.poll() is None, "the sweep ended before it could be killed part-way"
            time.sleep(0.02)
        else:
            pytest.fail("no run got part-way in time")
        os.killpg(proc.pid, signal.SIGKILL)  # the sweep and all its workers, with no chance to clean up
        proc.wait(timeout=30)
        # the workers too must be gone (and their run locks released) before the rerun looks at the runs:
        # on a loaded machine a killed worker can outlive its parent for a moment
        gone_by = time.monotonic() + 30
        while time.monotonic() < gone_by:
            try:
                os.killpg(proc.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
        assert proc.stdout is not None
        proc.stdout.close()
    done_at_kill = {r for r in runs if state_of(r) == "done"}
    reached_at_kill = {
        r: json.loads((r / "status.json").read_text())["step"]
        for r in runs
        if r not in done_at_kill and dpsac_runs.find_checkpoint(r) is not None
    }
    assert done_at_kill and reached_at_kill
    first_sweep = _events(out)[0]["sweep"]

    rerun = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stdout + rerun.stderr
    assert "sweep of 4 runs" in rerun.stdout and "0 failed" in rerun.stdout
    second = [e for e in _events(out) if e["sweep"] != first_sweep]
    for r in runs:
        name = r.relative_to(out).as_posix()
        assert state_of(r) == "done", name
        assert eval_steps(r) == [300, 600, 900, 1200], name  # each evaluation once, none lost
        progress = [int(ln.split(",")[0]) for ln in (r / "progress.csv").read_text().splitlines()[1:]]
        assert progress == sorted(set(progress)), name
        starts = [e for e in second if e["event"] == "start" and e["run"] == name]
        if r in done_at_kill:  # finished runs are skipped, not trained again
            assert not starts and any(e["event"] == "skip" and e["run"] == name for e in second), name
        elif r in reached_at_kill:  # part-way runs continue from their checkpoint
            assert [(e["mode"], e["reached"]) for e in starts] == [("resume", reached_at_kill[r])], name
        else:  # killed before their first checkpoint (or never started): begun again
            assert [e["mode"] for e in starts] in (["fresh"], ["restart"]), name
    # a third run of the same command trains nothing
    again = subprocess.run(cmd, capture_output=True, text=True, timeout=120)
    assert again.returncode == 0 and "4 already done (skipped)" in again.stdout, again.stdout + again.stderr


@pytest.mark.slow
def test_a_failing_variant_does_not_stop_the_others(tmp_path: Path) -> None:
    out = tmp_path / "runs"
    # a value no check can refuse before the run starts (tau=5 is refused by the plan, before anything runs): a GPU
    # that is not there is found where the run asks JAX for it, so the "bad" arm fails when it starts
    cmd = sweep_cmd(out, "--algos", "sac", "--seeds", "0", "--variants", "ok", "bad=device=cuda", total_steps=300)
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert result.returncode == 1, result.stdout + result.stderr
    assert state_of(out / "Hopper-v5" / "ok" / "seed_0") == "done"
    error = (out / "Hopper-v5" / "bad" / "seed_0" / "error.txt").read_text()
    assert error.startswith("ConfigError: device='cuda' is invalid: JAX sees no GPU") and "Traceback" in error
    assert "1 trained to the end now, 1 failed" in result.stdout
    assert "failed: Hopper-v5/bad/seed_0: ConfigError: device='cuda' is invalid" in result.stdout
    status = subprocess.run(
        [sys.executable, "-m", "dpsac.cli", "sweep", "--status", str(out)], capture_output=True, text=True, check=True
    ).stdout
    assert "Hopper-v5/bad/seed_0" in status and "failed" in status and "2 runs: 1 done" in status


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray at a time
def test_ray_backend_on_a_local_ray_on_loopback(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed here (pip install 'dpsac[ray]')")
    out = tmp_path / "runs"
    cmd = sweep_cmd(out, "--algos", "sac", "--seeds", "0", "1", "--backend", "ray", total_steps=300)
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "this node at 127.0.0.1" in result.stderr  # a private Ray: loopback only
    assert "2 trained to the end now" in result.stdout
    starts = [e for e in _events(out) if e["event"] == "start"]
    assert sorted(e["run"] for e in starts) == ["Hopper-v5/sac/seed_0", "Hopper-v5/sac/seed_1"]
    assert all(e["pid"] != os.getpid() for e in starts)
    for seed in (0, 1):
        assert eval_steps(out / "Hopper-v5" / "sac" / f"seed_{seed}") == [300]


@pytest.mark.slow
@pytest.mark.xdist_group("ray")  # one local Ray at a time
def test_ray_backend_trains_a_population_in_one_task(tmp_path: Path) -> None:
    pytest.importorskip("ray", reason="Ray is not installed here (pip install 'dpsac[ray]')")
    out = tmp_path / "runs"
    cmd = sweep_cmd(
        out, "--algos", "sac", "--seeds", "0", "1", "--backend", "ray", "--population", "2", total_steps=300
    )
    result = subprocess.run(cmd, capture_output=True, text=True, timeout=400)
    assert result.returncode == 0, result.stdout + result.stderr
    assert "ray: 2 runs in 1 tasks (populations) submitted" in result.stderr
    assert "2 trained to the end now" in result.stdout
    starts = [e for e in _events(out) if e["event"] == "start"]
    assert len({e["pid"] for e in starts}) == 1 and all(e["population"] == [0, 1] for e in starts)
    for seed in (0, 1):
        status = json.loads((out / "Hopper-v5" / "sac" / f"seed_{seed}" / "status.json").read_text())
        assert (status["state"], status["population"]) == ("done", [0, 1])


def test_ray_cluster_out_of_reach_is_one_line_and_writes_nothing(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    pytest.importorskip("ray", reason="Ray is not installed here (pip install 'dpsac[ray]')")
    monkeypatch.delenv("RAY_ADDRESS", raising=False)
    out = tmp_path / "runs"
    argv = ["sweep", "--algos", "sac", "--envs", "Hopper-v5", "--seeds", "0", "--out", str(out), "--backend", "ray"]
    assert main([*argv, "--address", "auto"]) == 2  # auto: a Ray already running on this machine, and there is none
    err = capsys.readouterr().err
    assert err.startswith("dpsac: error: address='auto' is invalid: cannot start or reach a Ray cluster")
    assert not out.exists()
