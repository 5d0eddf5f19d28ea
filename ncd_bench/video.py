"""Videos of grasp attempts (MP4 through imageio's ffmpeg plugin, GIF when ffmpeg is missing).

A :class:`VideoRecorder` is an ``on_step`` hook for :func:`ncd_bench.executor.execute_grasp`: it
renders the scene's ``overview`` camera every ``1 / fps`` seconds of simulated time.
"""

from __future__ import annotations

import logging
from pathlib import Path

import imageio.v3 as iio
import mujoco
import numpy as np

log = logging.getLogger(__name__)


class VideoRecorder:
    """Collect frames from a model camera at a fixed simulated frame rate."""

    def __init__(
        self,
        model: mujoco.MjModel,
        camera: str = "overview",
        fps: int = 25,
        width: int = 480,
        height: int = 352,  # multiples of 16 for H.264
    ) -> None:
        self.model = model
        self.camera = camera
        self.fps = fps
        self.frames: list[np.ndarray] = []
        self._renderer = mujoco.Renderer(model, height=height, width=width)
        self._next_t = -1.0

    def __call__(self, data: mujoco.MjData) -> None:
        if data.time + 1e-9 >= self._next_t:
            self._renderer.update_scene(data, camera=self.camera)
            self.frames.append(self._renderer.render().copy())
            self._next_t = data.time + 1.0 / self.fps

    def save(self, path: Path) -> Path:
        """Write the frames to ``path`` (.mp4, or .gif when no ffmpeg is available)."""
        path = Path(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        if not self.frames:
            return path
        frames = np.stack(self.frames)
        try:
            iio.imwrite(path, frames, fps=self.fps)
        except Exception as exc:  # no ffmpeg backend: fall back to an animated GIF
            path = path.with_suffix(".gif")
            log.warning("could not write MP4 (%s); writing %s instead", exc, path.name)
            iio.imwrite(path, frames, duration=1000 / self.fps, loop=0)
        return path

    def close(self) -> None:
        self._renderer.close()
