"""Offscreen pictures of a simulated trial: an MP4 video or a PNG contact sheet of key frames.

MuJoCo renders offscreen through the GL back end ``MUJOCO_GL`` names, read when mujoco is first
imported: :mod:`cobt.sim` sets EGL where there is no display.
"""

from __future__ import annotations

import os
from pathlib import Path

import mujoco
import numpy as np

from ..errors import SimulationError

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
        # A contact sheet shows SHEET_FRAMES of them: keep the states and draw those at the end.
        self._states: list[tuple[np.ndarray, np.ndarray, np.ndarray]] = []
        self._next = 0.0

    def __call__(self, *_args) -> None:
        if self.robot.time + 1e-9 >= self._next:
            data = self.robot.data
            if self.path.suffix.lower() == ".mp4":
                self.frames.append(self._draw(data))
            else:
                self._states.append(
                    (data.qpos.copy(), data.mocap_pos.copy(), data.mocap_quat.copy())
                )
            self._next += 1.0 / FPS

    def _draw(self, data) -> np.ndarray:
        self._renderer.update_scene(data, self._camera)
        return self._renderer.render().copy()

    def _draw_states(self, which) -> list[np.ndarray]:
        """The frames of the kept states at indices ``which``."""
        data = mujoco.MjData(self.robot.model)
        frames = []
        for i in which:
            data.qpos[:], data.mocap_pos[:], data.mocap_quat[:] = self._states[i]
            mujoco.mj_forward(self.robot.model, data)
            frames.append(self._draw(data))
        return frames

    def save(self) -> Path:
        import imageio.v2 as iio

        if not self.frames and not self._states:
            raise SimulationError("no frames were rendered")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.suffix.lower() == ".mp4":
            iio.mimwrite(self.path, self.frames, fps=FPS, macro_block_size=8)  # type: ignore[arg-type]  # imageio's stub wants an invariant List[ArrayLike]; a list of arrays is one
        else:
            idx = np.linspace(0, len(self._states) - 1, SHEET_FRAMES).round().astype(int)
            frames = self._draw_states(idx)
            top = np.concatenate(frames[: SHEET_FRAMES // 2], axis=1)
            bottom = np.concatenate(frames[SHEET_FRAMES // 2 :], axis=1)
            iio.imwrite(self.path, np.concatenate([top, bottom], axis=0))
        return self.path
