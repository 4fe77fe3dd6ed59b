"""Drawer pick-and-place (design §10): open the drawer, then put the 4 cm cube into it — composed
from the drawer skill (task ``drawer``) and the pick-and-place skill (task ``pick_place``), never
demonstrated as a whole.

Objects: the drawer task's ``cabinet`` (with its tracked ``drawer``, whose frame is the handle's
centre) and the pick-and-place ``cube``. The goal arrangement (``cobt scene capture
drawer_pick_place``) pulls the drawer ARRANGED_OPENING out and stands the cube on the drawer's
floor, CUBE_IN_DRAWER behind the handle (the middle of the part of the interior that is out of the
carcass), then lets physics settle: the cube's frame is then nearer the drawer's frame than the
cabinet's, so composition expresses the cube's goal in the drawer (the pick-and-place skill's own
goal, the tray, is absent) and runs the drawer skill first.

Success, from the physics state only: the drawer is open at least drawer.OPEN_REQUIRED; the cube's
centre lies inside the drawer's interior (|x − centre|, |y| within its half sizes less the cube's
half edge, in the drawer frame) and stands on its floor (within FLOOR_TOLERANCE of its half edge
above it); the cube rests; the cabinet stands upright; the gripper is open and the TCP more than
tasks.TCP_CLEARANCE from the cube. Where on the floor the cube stands is not judged: design §10's
criterion for this task is the drawer's plus the cube in it, and the composite evaluation
(cobt.sim.evaluation.COMPOSITE_EVALUATIONS, ``judge_places=False``) reports the cube's distance to its
composed place without requiring it within 2 cm, as it does for the kit's places.

Trials place the cabinet as the drawer task does (its region, turned by at most tasks.MAX_YAW) and
the cube anywhere in the workspace at least FINGER_CLEARANCE outside the outline of the cabinet with
its drawer fully open.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from ...errors import SimulationError
from ...geometry import Pose, quat_from_yaw
from .. import model as mdl
from .. import tasks
from . import drawer as dr

if TYPE_CHECKING:
    from ..robot import SimRobot

ARRANGED_OPENING = 0.17  # m, the demonstrations pull the drawer 16–18 cm out
# m, the cube's centre in the drawer (handle) frame: behind the handle, on the floor.
INTERIOR_FRONT = dr.HANDLE_STANDOFF + dr.PANEL_THICKNESS  # interior's front, behind the handle
CUBE_IN_DRAWER = (
    INTERIOR_FRONT + 0.07,
    0.0,
    -dr.HANDLE_HEIGHT + dr.DRAWER_FLOOR_TOP + mdl.CUBE_HALF,
)
FLOOR_TOLERANCE = 0.005  # m
FINGER_CLEARANCE = 0.075  # m between the cube's frame and the cabinet's outline at the start
# The cabinet with the drawer fully open, in the cabinet frame: x from the opened front to the
# carcass's back, y across.
OUTLINE_X = (-dr.HANDLE_HALF[0] - 0.01, dr.CARCASS_FRONT + dr.CABINET_DEPTH)
OUTLINE_HALF_Y = max(dr.CABINET_HALF_WIDTH, dr.PANEL_HALF_WIDTH)
SETTLE_S = 1.0  # s of physics after arranging, before the poses are read


def _outline_gap(xy, cabinet: tuple[float, float, float]) -> float:
    x, y, yaw = cabinet
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = xy[0] - x, xy[1] - y
    lx, ly = c * dx + s * dy, -s * dx + c * dy
    gx = max(OUTLINE_X[0] - lx, 0.0, lx - OUTLINE_X[1])
    gy = max(abs(ly) - OUTLINE_HALF_Y, 0.0)
    return float(np.hypot(gx, gy))


def layout_ok(
    placements: Mapping[str, tuple[float, float, float]], moved: str | None = None
) -> bool:
    """True when the cube is clear of the cabinet and its opened drawer (trial start rule; the
    one rule whichever object ``moved``)."""
    if "cube" not in placements or "cabinet" not in placements:
        return True
    return _outline_gap(placements["cube"][:2], placements["cabinet"]) >= FINGER_CLEARANCE


def _sample(
    rng: np.random.Generator, reverse: bool, reference, area: tasks.StartArea = tasks.WORKSPACE
) -> dict[str, tasks.Placement]:
    (x0, x1), (y0, y1) = dr.CABINET_REGION
    for _ in range(20_000):
        cabinet = (
            float(rng.uniform(x0, x1)),
            float(rng.uniform(y0, y1)),
            float(rng.uniform(-area.max_yaw, area.max_yaw)),
        )
        x, y = (float(v) for v in rng.uniform(area.lower, area.upper))
        cube = (x, y, float(rng.uniform(-area.max_yaw, area.max_yaw)))
        layout = {"cabinet": cabinet, "cube": cube}
        if layout_ok(layout) and area.reachable(x, y):
            return layout
    raise SimulationError("could not place the cabinet and the cube")  # pragma: no cover


def _success(robot: SimRobot) -> tuple[bool, str]:
    opening = dr.drawer_opening(robot)
    cube = robot.object_pose("cube")
    local = cube.relative_to(robot.object_pose("drawer")).position
    length, half_w = dr.DRAWER_INNER
    centre_x = INTERIOR_FRONT + length / 2
    half = mdl.CUBE_HALF * robot.size("cube")  # a cell's cube may be larger or smaller
    standing = CUBE_IN_DRAWER[2] - mdl.CUBE_HALF + half  # its centre's height when it stands
    problems = []
    if opening < dr.OPEN_REQUIRED:
        problems.append(
            f"drawer open {opening * 100:.1f} cm, less than {dr.OPEN_REQUIRED * 100:.1f} cm"
        )
    if abs(local[0] - centre_x) > length / 2 - half or abs(local[1]) > half_w - half:
        problems.append(
            f"cube centre ({local[0]:+.3f}, {local[1]:+.3f}) m in the drawer frame is "
            f"outside the drawer's interior ({INTERIOR_FRONT + half:.3f}…"
            f"{INTERIOR_FRONT + length - half:.3f}, ±{half_w - half:.3f})"
        )
    elif abs(local[2] - standing) > FLOOR_TOLERANCE:
        problems.append(
            f"cube centre {local[2] - standing + half:.3f} m above "
            f"the drawer floor, not standing on it ({half:.3f} m)"
        )
    # The cube at rest comes before the cabinet's tilt among the reasons.
    problems += [p for p in [tasks.moving_problem(robot, "cube")] if p]
    gap = float(np.linalg.norm(robot.ee_pose().position - cube.position))
    problems += tasks.release_problems(
        robot, [(gap, "the cube")], tilted=("the cabinet", robot.object_pose("cabinet").quaternion)
    )
    return tasks.verdict(
        problems,
        (
            f"drawer open {opening * 100:.1f} cm, cube resting in it at ({local[0]:+.3f}, "
            f"{local[1]:+.3f}) m from the handle, gripper open"
        ),
    )


def _arrange(rng: np.random.Generator) -> dict[str, Pose]:
    import mujoco

    from ..robot import SimRobot

    x, y, yaw = dict(_LAYOUT)["cabinet"]
    layout = {
        "cabinet": (
            x + rng.uniform(-0.02, 0.02),
            y + rng.uniform(-0.02, 0.02),
            yaw + rng.uniform(-0.1, 0.1),
        ),
        "cube": dict(_LAYOUT)["cube"],
    }
    robot = SimRobot("drawer_pick_place", placements=layout, seed=int(rng.integers(1 << 30)))
    m, d = robot.model, robot.data
    d.qpos[m.jnt_qposadr[m.joint("drawer").id]] = ARRANGED_OPENING + rng.uniform(-0.005, 0.005)
    mujoco.mj_forward(m, d)
    jitter = rng.uniform(-0.003, 0.003, 2)
    spot = (CUBE_IN_DRAWER[0] + jitter[0], CUBE_IN_DRAWER[1] + jitter[1], CUBE_IN_DRAWER[2] + 0.001)
    cube = robot.object_pose("drawer").compose(
        Pose.of(spot, quat_from_yaw(rng.uniform(-0.05, 0.05)))
    )
    # Set 1 mm above the drawer's floor, the cube settles onto it.
    tasks.set_free_pose(robot, "cube", cube)
    return tasks.settled_poses(robot, SETTLE_S)


_LAYOUT = (("cabinet", (0.33, 0.2, 0.0)), ("cube", (0.5, -0.2, 0.0)))

# A task declaration: keyword data, alike in every scene by nature.
tasks.register_task(
    tasks.TaskSpec(
        name="drawer_pick_place",
        target="cube",
        goal="drawer",
        objects=(("cabinet", "cabinet"), ("cube", "cube")),
        default_layout=_LAYOUT,
        description="open the drawer and put the cube into it (composed from the drawer and "
        "pick-and-place skills)",
        tracked=("drawer",),
        sampler=_sample,
    ),
    _success,
)
tasks.register_goal_arrangement("drawer_pick_place", _arrange)
