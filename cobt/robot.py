"""The robot boundary: what the executor and the services see of an arm, its gripper and the
tracked objects. The MuJoCo robot (:class:`cobt.sim.robot.SimRobot`) is one implementation; a
driver for a real arm (a UR5e over RTDE with a motion-capture feed) is one new module that
implements the same few members, and nothing else changes.

Frames and units: every pose is in the robot base frame, positions in metres, unit quaternions
scalar first (w, x, y, z). The TCP is the tool centre point between the fingertip pads.

Two members are optional, and a robot without them runs every tree as before:
``object_symmetry(name) -> Symmetry | None``, what the cell knows of an object's shape, and
``path_error(poses, dt) -> float``, the arm's own check of a planned TCP path (a real arm's driver
answers it with its IK, as ur_rtde's ``getInverseKinematics`` does). With both, a tree may run a
symmetric object's actions in whichever of its equivalent frames the arm can follow
(:mod:`cobt.symmetry`).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np

from .geometry import Pose


@dataclass(frozen=True)
class Symmetry:
    """An object that looks the same turned by 2π/``order`` about the vertical axis through
    ``centre`` (m, in the object's tracked frame): a square bowl has order 4 about the centre of
    its floor, wherever its tracked frame's origin lies."""

    order: int
    centre: np.ndarray


class Robot(Protocol):
    """An arm with a parallel gripper and an object tracker.

    ``dt``: the control period in seconds (0.002 s, 500 Hz, like UR's RTDE); ``object_names``: the
    tracked objects whose poses :meth:`object_pose` reports.
    """

    dt: float
    object_names: tuple[str, ...]

    @property
    def time(self) -> float:
        """Seconds since the robot started (simulated or wall-clock)."""
        ...

    def ee_pose(self) -> Pose:
        """The measured TCP pose."""
        ...

    def gripper(self) -> float:
        """Measured closedness: 0 fully open … 1 fully closed."""
        ...

    def object_pose(self, name: str) -> Pose:
        """The tracked pose of object ``name`` (its frame as the tracker defines it)."""
        ...

    def command(self, pose: Pose | None = None, gripper: float | None = None) -> None:
        """Set the TCP target pose and/or the gripper command (0 open … 1 closed); each is kept
        until changed, None leaves it as it is."""
        ...

    def step(self, n: int = 1) -> None:
        """Let ``n`` control periods pass: the arm servos towards the commanded pose meanwhile
        (a simulator advances its physics; a real arm's driver waits for its controller)."""
        ...
