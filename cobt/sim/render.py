"""Offscreen pictures of a simulated trial: an MP4 video or a PNG contact sheet of key frames.

MuJoCo renders offscreen through EGL (Mesa's software renderer on a CPU-only Linux box) unless
``MUJOCO_GL`` says otherwise; set before mujoco is imported, so import this module first.
"""

from __future__ import annotations

import os
from pathlib import Path

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402

from ..errors import SimulationError  # noqa: E402

FPS = 25
SHEET_FRAMES = 8


class TrialRecorder:
    """Collects frames of a robot's scene every ``1/FPS`` s of simulated time."""

    def __init__(self, robot, path: str | Path, width: int = 480, height: int = 360):
        self.path = Path(path)
        if self.path.suffix.lower() not in (".mp4", ".png"):
            raise SimulationError(
                f"--render {self.path}: use a .mp4 (video) or .png (key frames) file"
            )
        self.robot = robot
        try:
            self._renderer = mujoco.Renderer(robot.model, height, width)
        except Exception as exc:  # the GL back end is a system library: name it in the error
            raise SimulationError(
                f"cannot render offscreen with MUJOCO_GL={os.environ.get('MUJOCO_GL')}: {exc}. "
                "On Debian install libegl-mesa0 (EGL) or libosmesa6 and set MUJOCO_GL=osmesa"
            ) from None
        self._camera = mujoco.MjvCamera()
        self._camera.lookat[:] = [0.35, 0.0, 0.12]
        self._camera.distance = 1.75
        self._camera.azimuth = 150.0
        self._camera.elevation = -28.0
        self.frames: list[np.ndarray] = []
        self._next = 0.0

    def __call__(self, *_args) -> None:
        if self.robot.time + 1e-9 >= self._next:
            self._renderer.update_scene(self.robot.data, self._camera)
            self.frames.append(self._renderer.render().copy())
            self._next += 1.0 / FPS

    def save(self) -> Path:
        import imageio.v2 as iio

        if not self.frames:
            raise SimulationError("no frames were rendered")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() == ".mp4":
            iio.mimwrite(self.path, self.frames, fps=FPS, macro_block_size=8)  # type: ignore[arg-type]  # imageio's stub wants an invariant List[ArrayLike]; a list of arrays is one
        else:
            idx = np.linspace(0, len(self.frames) - 1, SHEET_FRAMES).round().astype(int)
            top = np.concatenate([self.frames[i] for i in idx[: SHEET_FRAMES // 2]], axis=1)
            bottom = np.concatenate([self.frames[i] for i in idx[SHEET_FRAMES // 2 :]], axis=1)
            iio.imwrite(self.path, np.concatenate([top, bottom], axis=0))
        return self.path
