"""Videos of evaluation episodes: MuJoCo's offscreen renderer, headless, into an mp4 or a WebM through
imageio-ffmpeg, or into an animated GIF (at most ``GIF_FPS`` frames a second, for pages that play no video).

Rendering needs an OpenGL that works without a display: EGL where there is a GPU (Debian package libegl1),
OSMesa on the CPU (libosmesa6). MuJoCo picks it from ``MUJOCO_GL``; an explicit setting is kept.
"""

from __future__ import annotations

import contextlib
import ctypes.util
import importlib.util
import math
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import gymnasium as gym
import numpy as np

from dpsac.config import ConfigError
from dpsac.envs import _make_raw

GL_PACKAGES = {"egl": "libegl1", "osmesa": "libosmesa6"}
GL_LIBRARIES = {"egl": "EGL", "osmesa": "OSMesa"}  # as ctypes.util.find_library names them
# the encoder of each kind of file: ffmpeg's for the videos, Pillow's (through imageio) for the GIF
CODECS = {".mp4": "libx264", ".webm": "libvpx-vp9", ".gif": "pillow"}
GIF_FPS = 25  # a GIF's frame delay is in hundredths of a second, and browsers slow down delays under 0.02 s


def _missing_gl(backend: str, reason: str) -> str:
    package = GL_PACKAGES.get(backend, f"{GL_PACKAGES['osmesa']} or {GL_PACKAGES['egl']}")
    return (
        f"cannot render offscreen with MUJOCO_GL={backend!r} ({reason}); it needs the system package {package} "
        f"(Debian/Ubuntu: apt-get install {package})"
    )


def _has_gpu() -> bool:
    return Path("/dev/nvidia0").exists() or any(Path("/dev/dri").glob("renderD*"))


def headless_gl() -> str:
    """Choose MuJoCo's offscreen OpenGL before the first render context exists; returns the backend."""
    backend = os.environ.get("MUJOCO_GL", "").strip().lower()
    if not backend:
        backend = "egl" if _has_gpu() else "osmesa"
        os.environ["MUJOCO_GL"] = backend
    return backend


def check_path(path: Path) -> None:
    """Refuse, before anything is rendered, a video that could not be written (ConfigError, one line)."""
    from dpsac.runs.files import check_output_file

    if path.suffix not in CODECS:
        raise ConfigError(f"video={str(path)!r} is invalid: the name must end in {', '.join(CODECS)}")
    check_output_file(path, "video")


def render_env(env_id: str, size: tuple[int, int] | None = None) -> gym.Env:
    """The task, made to render RGB frames offscreen (``size``: width, height; MuJoCo's default 480 x 480)."""
    # checked before anything is rendered or written
    missing = [name for name in ("imageio", "imageio_ffmpeg") if importlib.util.find_spec(name) is None]
    if missing:
        raise ConfigError(f"--video needs {' and '.join(missing)}, not installed: pip install 'dpsac[video]'")
    backend = headless_gl()
    library = GL_LIBRARIES.get(backend)
    if library is not None and ctypes.util.find_library(library) is None:
        raise ConfigError(_missing_gl(backend, f"lib{library} not found"))
    kwargs: dict[str, Any] = {"render_mode": "rgb_array"}
    if size is not None:
        if min(size) <= 0:
            raise ConfigError(f"video size {list(size)} is invalid: width and height must be positive")
        kwargs.update(width=size[0], height=size[1])
    try:
        env = _make_raw(env_id, **kwargs)
    except TypeError as e:  # a task that takes no width/height (not MuJoCo's)
        raise ConfigError(f"env={env_id!r} cannot render at a chosen size ({e}); leave --video-size out") from e
    model = getattr(env.unwrapped, "model", None)
    if backend == "osmesa" and model is not None and hasattr(model, "vis"):
        # a smaller shadow map and no multisampling look the same at video sizes and render faster in software;
        # set before the first render creates the GL context that reads them
        model.vis.quality.shadowsize = min(int(model.vis.quality.shadowsize), 1024)
        model.vis.quality.offsamples = 0
    renderer = getattr(env.unwrapped, "mujoco_renderer", None)
    if model is not None and renderer is not None:
        import mujoco

        # Gymnasium (1.4) draws with a free camera fixed where the episode starts, which a running agent leaves
        # within seconds; the task's own "track" camera follows its centre of mass, as earlier Gymnasiums drew it
        track = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, "track")
        if track != -1:
            renderer.camera_id = track
    return env


class FrameRecorder(gym.Wrapper):
    """Hands the frame after every reset and step to a video writer: the video shows the very episodes run."""

    def __init__(self, env: gym.Env, writer: Any) -> None:
        super().__init__(env)
        self.writer = writer
        self.frames = 0

    def _record(self) -> None:
        try:
            frame = self.env.render()
        except gym.error.DependencyNotInstalled as e:  # a task drawn by other means (pygame, say)
            raise ConfigError(f"cannot render this task: {e}") from e
        except Exception as e:  # the first render is where an OpenGL that does not work shows
            raise ConfigError(_missing_gl(os.environ.get("MUJOCO_GL", ""), f"{type(e).__name__}: {e}")) from e
        try:
            self.writer.append_data(np.asarray(frame, np.uint8))
        except (OSError, RuntimeError, ValueError) as e:  # the encoder gone mid-way (a full disk, a killed ffmpeg)
            raise ConfigError(f"could not write the video: {_first_line(e)}") from None
        self.frames += 1

    def reset(self, **kwargs: Any) -> Any:
        out = self.env.reset(**kwargs)
        self._record()
        return out

    def step(self, action: Any) -> Any:
        out = self.env.step(action)
        self._record()
        return out


class GifWriter:
    """Keeps every ``every``-th frame and writes them as one looping GIF when closed."""

    def __init__(self, path: Path, fps: float, every: int) -> None:
        self.path, self.fps, self.every = path, fps, every
        self.frames: list[Any] = []  # as imageio types them
        self.seen = 0

    def append_data(self, frame: np.ndarray) -> None:
        if self.seen % self.every == 0:
            self.frames.append(frame)
        self.seen += 1

    def close(self) -> None:
        import imageio.v2 as iio

        if self.frames:
            iio.mimsave(self.path, self.frames, format="GIF", duration=1000 / self.fps, loop=0)


def _first_line(e: BaseException) -> str:
    """An encoder's error in one line: ffmpeg's own output follows its first line."""
    text = str(e).strip() or type(e).__name__
    return text.splitlines()[0]


def _writer(path: Path, rate: float) -> Any:
    import imageio.v2 as iio

    if path.suffix == ".gif":
        every = max(1, math.ceil(rate / GIF_FPS))  # real time still: fewer frames, each shown longer
        return GifWriter(path, rate / every, every)
    # macro_block_size=2: the encoders' yuv420p needs even sides; imageio's default 16 would resize more sizes
    params = ["-crf", "36", "-b:v", "0"] if path.suffix == ".webm" else None  # VP9's constant quality mode
    return iio.get_writer(
        path, format="FFMPEG", mode="I", fps=rate, codec=CODECS[path.suffix], macro_block_size=2, output_params=params
    )


@contextlib.contextmanager
def record(env: gym.Env, path: str | Path, fps: float | None = None) -> Iterator[FrameRecorder]:
    """Record every frame of ``env`` while in the block into ``path`` (.mp4, .webm or .gif), written whole or
    not at all.

    ``fps`` defaults to the task's own rate (``render_fps``), so the video plays in real time; a GIF keeps every
    n-th frame so that it plays at most ``GIF_FPS`` frames a second, in real time too.
    """
    path = Path(path)
    rate = fps or env.metadata.get("render_fps") or 30
    tmp = path.with_name(f".{path.stem}.tmp{path.suffix}")  # the writer picks the format by the suffix
    writer = _writer(tmp, rate)
    done = False
    try:
        yield FrameRecorder(env, writer)
        done = True
    finally:
        try:
            writer.close()
        except (OSError, RuntimeError, ValueError) as e:  # the encoder's last frames could not be written
            if done:
                done = False
                raise ConfigError(f"could not write the video {str(path)!r}: {_first_line(e)}") from None
        finally:
            env.close()  # free the GL context now: at interpreter exit its destructor fails noisily
            if done:
                tmp.replace(path)
            else:
                tmp.unlink(missing_ok=True)
