"""Everything simulated (design §10): the MuJoCo UR5e with its parallel gripper (``robot``,
``model``), the task scenes with their success checks and goal arrangements (``tasks``,
``scenes/``), the scripted demonstrators (``recorder``, ``demonstrators/``), the trial runner and
reactive harness (``trial``, ``reactive``), the evaluation protocol (``evaluation``) and offscreen
pictures (``render``).

Importing this package registers every task and demonstrator. It also picks MuJoCo's offscreen GL
back end, which mujoco reads once, when it is first imported (every mujoco import of the project
is under this package): EGL (Mesa's software renderer on a CPU-only Linux box) when there is no
display and ``MUJOCO_GL`` is not set; with a display, mujoco's own default (GLFW).
"""

import os

if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
    os.environ.setdefault("MUJOCO_GL", "egl")

from . import demonstrators, scenes  # noqa: F401 (register the tasks and their scripts)
from .robot import SimRobot
from .tasks import TASKS, TaskSpec, sample_placements, success

__all__ = ["TASKS", "SimRobot", "TaskSpec", "sample_placements", "success"]
