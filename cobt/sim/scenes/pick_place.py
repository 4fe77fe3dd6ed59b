"""Pick-and-place (the paper's first task): a 4 cm cube carried into a tray. The tray's MJCF is the
model's open box (``model.open_box_xml``); success: the cube resting inside the tray's inner bounds
on its floor, the gripper open and the TCP clear of the cube. The goal arrangement
(``cobt scene capture pick_place``) drops the cube into the tray at a seeded spot and turn.
"""

from __future__ import annotations

import numpy as np

from ...geometry import Pose, quat_from_yaw
from .. import model as mdl
from .. import tasks
from ..robot import SimRobot

SETTLE_CAPTURE_S = 1.0  # s of physics after placing the cube, before the poses are read

SPEC = tasks.carry_task(
    "pick_place", ("cube", "cube"), ("tray", "tray"), "pick the 4 cm cube and place it in the tray"
)


def success(robot: SimRobot) -> tuple[bool, str]:
    cube, tray = robot.object_pose("cube"), robot.object_pose("tray")
    in_tray = cube.relative_to(tray).position
    hx, hy = mdl.TRAY_INNER_HALF
    half = mdl.CUBE_HALF * robot.size("cube")  # a cell's cube may be larger or smaller
    problems = []
    if abs(in_tray[0]) > hx or abs(in_tray[1]) > hy:
        problems.append(
            f"cube centre ({in_tray[0]:+.3f}, {in_tray[1]:+.3f}) m in the tray frame is outside "
            f"the inner bounds ±{hx:.3f} × ±{hy:.3f} m"
        )
    elif abs(in_tray[2] - half) > tasks.FLOOR_TOLERANCE:
        problems.append(
            f"cube centre is {in_tray[2]:.3f} m above the tray floor, not resting on it "
            f"({half:.3f} m)"
        )
    return tasks.put_in_verdict(
        robot,
        "cube",
        "tray",
        problems,
        f"cube resting in the tray at ({in_tray[0]:+.3f}, {in_tray[1]:+.3f}) m from its centre",
    )


def arrangement(rng: np.random.Generator) -> dict[str, Pose]:
    """The cube dropped into the tray (seeded random spot and turn inside it), settled."""
    robot = SimRobot("pick_place", placements=tasks.sample_placements("pick_place", rng), seed=0)
    tray = robot.object_pose("tray")
    margin = mdl.CUBE_HALF * np.sqrt(2) + 0.005
    hx, hy = mdl.TRAY_INNER_HALF
    spot = (
        rng.uniform(-hx + margin, hx - margin),
        rng.uniform(-hy + margin, hy - margin),
        mdl.CUBE_HALF + 0.001,
    )
    cube = tray.compose(Pose.of(spot, quat_from_yaw(rng.uniform(-0.4, 0.4))))
    # Set 1 mm above the tray floor, the cube falls into place.
    tasks.set_free_pose(robot, "cube", cube)
    return tasks.settled_poses(robot, SETTLE_CAPTURE_S)


tasks.register_task(SPEC, success)
tasks.register_goal_arrangement("pick_place", arrangement)
