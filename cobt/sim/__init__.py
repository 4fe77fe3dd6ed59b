"""Everything simulated (design §10): the MuJoCo UR5e with its parallel gripper (``robot``,
``model``), the task scenes with their success checks and goal arrangements (``tasks``,
``scenes/``), the scripted demonstrators (``recorder``, ``demonstrators/``), the trial runner and
reactive harness (``trial``, ``reactive``), the evaluation protocol (``evaluation``) and offscreen
pictures (``render``).

Importing this package registers every task and demonstrator.
"""

from . import demonstrators, scenes  # noqa: F401 (register the tasks and their scripts)
from .robot import SimRobot
from .tasks import TASKS, TaskSpec, sample_placements, success

__all__ = ["TASKS", "SimRobot", "TaskSpec", "sample_placements", "success"]
