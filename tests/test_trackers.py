"""Logging integrations: TensorBoard always; Weights & Biases only with --wandb, offline without a network."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

from dpsac.agents import resolve
from dpsac.cli import main
from dpsac.config import Config, ConfigError
from dpsac.runs import config_differences
from dpsac.runs.trackers import WANDB_ID_FILE, Trackers


@pytest.fixture
def offline_wandb(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    """W&B offline, with its settings and caches in the test's own directory rather than the home directory."""
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")
    for var in ("WANDB_CONFIG_DIR", "WANDB_CACHE_DIR", "WANDB_DATA_DIR"):
        monkeypatch.setenv(var, str(tmp_path / "wandb-home"))


def test_wandb_offline_records_the_scalars_and_resumes_the_same_run(offline_wandb: None, tmp_path: Path) -> None:
    pytest.importorskip("wandb")  # the [wandb] extra; the dev extra installs it
    run_dir = tmp_path / "runs" / "Hopper-v5" / "dpsac" / "seed_0"
    run_dir.mkdir(parents=True)
    cfg = resolve(Config(wandb=True, wandb_project="dpsac-test"))
    trackers = Trackers(cfg, run_dir, purge_step=None)
    assert trackers.wandb is not None and trackers.wandb.name == "Hopper-v5/dpsac/seed_0"
    assert trackers.wandb.config["select"] == "min-logp"
    trackers.add_scalar("eval/return_mean", 12.5, 1_000)
    trackers.flush()
    trackers.close()
    run_id = (run_dir / "wandb" / WANDB_ID_FILE).read_text()
    offline = list((run_dir / "wandb").glob(f"offline-run-*-{run_id}"))
    assert len(offline) == 1 and any(offline[0].glob("*.wandb"))
    assert any(p.name.startswith("events.out.tfevents") for p in run_dir.iterdir())  # TensorBoard as always

    resumed = Trackers(cfg, run_dir, purge_step=1_000)
    assert resumed.wandb is not None and resumed.wandb.id == run_id
    resumed.close()


def test_without_wandb_only_tensorboard(tmp_path: Path) -> None:
    trackers = Trackers(resolve(Config()), tmp_path, purge_step=None)
    assert trackers.wandb is None
    trackers.add_scalar("train/q", 1.0, 1)
    trackers.close()
    assert [p.name.split(".")[0] for p in tmp_path.iterdir()] == ["events"]


def test_wandb_without_the_package_is_one_clear_line(
    monkeypatch: pytest.MonkeyPatch, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.setitem(sys.modules, "wandb", None)  # as if it were not installed
    with pytest.raises(ConfigError, match=r"pip install 'dpsac\[wandb\]'"):
        resolve(Config(wandb=True))
    assert main(["train", "--wandb", "--out", str(tmp_path / "runs")]) == 2
    err = capsys.readouterr().err
    assert "pip install 'dpsac[wandb]'" in err and err.count("\n") == 1
    assert not (tmp_path / "runs").exists()  # nothing written
    resolve(Config(wandb=False))  # never required


def test_wandb_can_be_switched_on_when_resuming() -> None:
    """It changes where the scalars go, not what is computed: a run started without it resumes with it."""
    saved = Config().to_dict()
    assert config_differences(saved, Config(wandb=True, wandb_project="other").to_dict()) == []
    del saved["wandb"], saved["wandb_project"]  # a run directory from before the option existed
    assert config_differences(saved, Config().to_dict()) == []


def test_tensorboard_writes_without_importing_torch_which_stays_importable(tmp_path: Path) -> None:
    pytest.importorskip("torch")  # the [bench] extra, which CI installs: where tensorboardX would import it
    code = (
        "import sys\n"
        "from pathlib import Path\n"
        "from dpsac.agents import resolve\n"
        "from dpsac.config import Config\n"
        "from dpsac.runs.trackers import Trackers\n"
        f"t = Trackers(resolve(Config()), Path({str(tmp_path)!r}), purge_step=None)\n"
        "t.add_scalar('eval/return_mean', 1.5, 10)\n"
        "t.close()\n"
        "assert 'torch' not in sys.modules, 'tensorboardX imported torch'\n"
        "import torch\n"  # refused for tensorboardX's import only
        "print(torch.__name__)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "torch"
    assert any(p.name.startswith("events.out.tfevents") for p in tmp_path.iterdir())
