"""Videos: headless offscreen rendering of a real MuJoCo task on the CPU, written as an mp4 and read back."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path
from typing import Any

import imageio.v2 as iio
import mujoco
import numpy as np
import pytest

from dpsac import video
from dpsac.agents import resolve
from dpsac.config import Config, ConfigError
from dpsac.envs import Spaces

from helpers import random_policy

HOPPER = Spaces(obs_dim=11, act_dim=3, act_low=(-1.0,) * 3, act_high=(1.0,) * 3)


def read_video(path: Path) -> tuple[int, tuple[int, int], float, np.ndarray]:
    """(frame count, (width, height), fps, frame 0) as a reader of the file sees them: every frame decoded."""
    reader = iio.get_reader(path, format="FFMPEG")
    meta = reader.get_meta_data()
    reader.close()
    frames = iio.mimread(path, format="FFMPEG", memtest=False)
    return len(frames), tuple(meta["size"]), float(meta["fps"]), np.asarray(frames[0])


@pytest.fixture
def gl(monkeypatch: pytest.MonkeyPatch) -> None:
    """Let video.headless_gl choose the backend, as for a user who set nothing; undone after the test."""
    monkeypatch.setenv("MUJOCO_GL", "")
    monkeypatch.setenv("PYOPENGL_PLATFORM", "")


def test_a_few_frames_of_hopper_render_headless_into_an_mp4(gl: None, tmp_path: Path) -> None:
    env = video.render_env("Hopper-v5", (96, 64))
    path = tmp_path / "hopper.mp4"
    with video.record(env, path) as recorder:
        recorder.reset(seed=0)
        for _ in range(9):
            recorder.step(np.zeros(3, np.float32))
    assert recorder.frames == 10
    frames, size, fps, first = read_video(path)
    assert (frames, size, fps) == (10, (96, 64), 125.0)  # Hopper's own rate: plays in real time
    assert first.shape == (64, 96, 3) and first.std() > 10  # a picture, not a blank frame
    assert sorted(p.name for p in tmp_path.iterdir()) == ["hopper.mp4"]  # the temporary file is gone


@pytest.mark.parametrize(("suffix", "frames", "fps"), [(".webm", 12, 125.0), (".gif", 3, 25.0)])
def test_a_webm_keeps_every_frame_and_a_gif_every_fifth_in_real_time(
    gl: None, tmp_path: Path, suffix: str, frames: int, fps: float
) -> None:
    env = video.render_env("Hopper-v5", (96, 64))
    path = tmp_path / f"hopper{suffix}"
    with video.record(env, path) as recorder:
        recorder.reset(seed=0)
        for _ in range(11):
            recorder.step(np.zeros(3, np.float32))
    assert recorder.frames == 12
    if suffix == ".gif":  # Hopper renders 125 frames a second: a GIF keeps frames 0, 5 and 10, each for 40 ms
        gif = iio.mimread(path, format="GIF")
        assert len(gif) == frames and np.asarray(gif[0]).shape[:2] == (64, 96)
        assert iio.get_reader(path, format="GIF").get_meta_data()["duration"] == 1000 / fps
    else:
        n, size, rate, first = read_video(path)
        assert (n, size, rate) == (frames, (96, 64), fps) and first.std() > 10
    assert sorted(p.name for p in tmp_path.iterdir()) == [path.name]


@pytest.mark.parametrize("task", ["HalfCheetah-v5", "Hopper-v5"])
def test_the_camera_follows_an_agent_that_runs_away(gl: None, task: str) -> None:
    # a free camera stays where the episode started, so a policy that runs left the picture within seconds
    env = video.render_env(task, (32, 24))
    env.reset(seed=0)
    sim: Any = env.unwrapped  # a MujocoEnv
    env.render()
    scene = sim.mujoco_renderer.viewer.scn  # what the last frame was drawn with
    before = np.array(scene.camera[0].pos)
    sim.data.qpos[0] += 10.0  # the root 10 m further along the track
    mujoco.mj_forward(sim.model, sim.data)
    env.render()
    np.testing.assert_allclose(np.array(scene.camera[0].pos) - before, [10.0, 0.0, 0.0], atol=1e-6)
    env.close()


def test_a_failed_recording_leaves_no_file(gl: None, tmp_path: Path) -> None:
    env = video.render_env("Hopper-v5", (32, 32))
    with pytest.raises(RuntimeError, match="policy failed"), video.record(env, tmp_path / "x.mp4") as recorder:
        recorder.reset(seed=0)
        raise RuntimeError("policy failed")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("when", ["append", "close"])
def test_an_encoder_that_fails_mid_way_is_one_line_and_leaves_no_file(
    gl: None, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, when: str
) -> None:
    class Failing:  # ffmpeg gone half-way: imageio raises its pipe's error, with ffmpeg's output after a newline
        def append_data(self, frame: object) -> None:
            if when == "append":
                raise OSError("[Errno 32] Broken pipe\n\nFFMPEG COMMAND:\nffmpeg -y ...")

        def close(self) -> None:
            if when == "close":
                raise RuntimeError("ffmpeg returned exit code 1\nits output")

    monkeypatch.setattr(video, "_writer", lambda path, rate: Failing())
    env = video.render_env("Hopper-v5", (32, 32))
    with pytest.raises(ConfigError) as caught, video.record(env, tmp_path / "x.mp4") as recorder:
        recorder.reset(seed=0)
    message = str(caught.value)
    assert "\n" not in message and message.startswith("could not write the video"), message
    assert ("Broken pipe" if when == "append" else "exit code 1") in message
    assert list(tmp_path.iterdir()) == []


def test_eval_video_command(tmp_path: Path) -> None:
    """`dpsac eval --video` records exactly the episodes it evaluates, and leaves nothing in the working directory."""
    run_dir = tmp_path / "run"
    random_policy(run_dir, resolve(Config(algo="dpsac", env="Hopper-v5", hidden=(32, 32))), HOPPER, seed=0)
    cwd = tmp_path / "cwd"
    cwd.mkdir()
    out = tmp_path / "eval.mp4"
    args = ["eval", str(run_dir), "--episodes", "2", "--json", "--video", str(out), "--video-size", "64", "48"]
    proc = subprocess.run(
        [sys.executable, "-m", "dpsac.cli", *args],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=cwd,
        env={k: v for k, v in os.environ.items() if k not in ("MUJOCO_GL", "PYOPENGL_PLATFORM")},
    )
    assert proc.returncode == 0, proc.stderr
    result = json.loads(proc.stdout)
    assert result["frames"] == sum(result["lengths"]) + 2  # each episode's first frame, then one per step
    frames, size, _, _ = read_video(out)
    assert (frames, size) == (result["frames"], (64, 48))
    assert list(cwd.iterdir()) == []  # no MUJOCO_LOG.TXT, no temporary files


def test_video_refuses_bad_paths_before_rendering(tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match=r"'.*x\.avi' is invalid: the name must end in \.mp4, \.webm, \.gif"):
        video.check_path(tmp_path / "x.avi")
    with pytest.raises(ConfigError, match="is not a directory"):
        video.check_path(tmp_path / "missing" / "x.mp4")


def test_a_missing_offscreen_opengl_names_the_package_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MUJOCO_GL", "osmesa")  # an explicit choice is kept
    monkeypatch.setattr(video.ctypes.util, "find_library", lambda name: None)
    with pytest.raises(ConfigError, match=r"MUJOCO_GL='osmesa' \(libOSMesa not found\).*apt-get install libosmesa6"):
        video.render_env("Hopper-v5")
    assert video.headless_gl() == "osmesa"
