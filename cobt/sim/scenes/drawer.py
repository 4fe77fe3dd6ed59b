"""The drawer task (design §10): grasp the handle of a drawer and pull it open along its slide.

Objects. ``cabinet``: a heavy (CABINET_MASS) open-fronted carcass resting on the table, a free body
whose bottom grips the table (friction 1.2), so that pulling the drawer does not drag it. Its
frame lies on the table top, in front of the carcass, right under the handle of the fully opened
drawer (DRAWER_TRAVEL out), x pointing into the cabinet, z up: the tracked cabinet pose marks where
the opened handle ends up. ``drawer``: an open-topped box on a damped slide joint (also named
``drawer``) inside the cabinet, opening along the cabinet's −x, 0 … DRAWER_TRAVEL; with the
cabinet at yaw 0 it opens towards the robot. Its frame, the tracked drawer pose, is the centre of
its handle: a horizontal bar along the drawer front, above the front panel, which the gripper
(pointing down, fingers closing along the cabinet's x) grasps from above, one finger in front of
the bar and one behind it. When open, the drawer shows an interior of about 15 × 18 cm from above,
room to put a 4 cm cube into it (its floor top is DRAWER_FLOOR_TOP above the table).

The drawer is a child body of the cabinet, so MuJoCo filters their contacts: the slide joint is the
rail. The drawer touches the table, the gripper and anything placed in it.

Success, from the physics state only: the drawer is open by at least OPEN_FRACTION of the longest
demonstrated pull (the demonstrator pulls DEMO_TRAVEL, so at least OPEN_REQUIRED), it rests, the
cabinet stands upright, the gripper is open (closedness below tasks.OPEN_BELOW), no gripper part
touches the drawer and the TCP is more than tasks.TCP_CLEARANCE from the handle's centre.

Trials (``_sample``): the cabinet alone is placed, its frame inside CABINET_REGION, turned by at
most ``tasks.MAX_YAW``, with the handle at least ``tasks.MIN_DIRECTION_DY`` to the side of the
robot's home that the demonstration's handle was on, or to the other side when reversed: the reach
then goes the opposite way in y. Reactive trials move the cabinet (drawer closed) while the hand
reaches for the handle, and again (drawer open, hand letting go) while it retreats; moving it while
the drawer is held would tear the handle out of the grasp.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from ...errors import SimulationError
from .. import model as mdl
from .. import tasks

if TYPE_CHECKING:
    from ..robot import SimRobot

# Geometry, in the cabinet's frame unless said otherwise (m).
DRAWER_TRAVEL = 0.20  # slide range 0 … this
CABINET_HEIGHT = 0.10  # carcass top
CABINET_DEPTH = 0.27  # carcass, along x
CABINET_HALF_WIDTH = 0.115  # carcass, along y
CABINET_WALL = 0.01
CABINET_BOTTOM = 0.012  # bottom plate thickness
# kg per carcass part: 15 kg in all, most of it low in the bottom plate.
CABINET_MASSES = {"bottom": 7.0, "top": 2.0, "side": 2.0, "back": 2.0}
HANDLE_HEIGHT = CABINET_HEIGHT + 0.026  # handle centre above the table
HANDLE_HALF = (0.008, 0.06, 0.014)  # bar half sizes (x across, y along, z): all four pad bumps bear
HANDLE_STANDOFF = 0.02  # handle centre in front of the panel's front face
PANEL_THICKNESS = 0.015
PANEL_HALF_WIDTH = 0.12
DRAWER_INNER = (0.21, 0.09)  # interior length (x) and half width (y)
DRAWER_WALL = 0.01
DRAWER_FLOOR = (0.015, 0.025)  # floor bottom and top above the table
DRAWER_WALL_TOP = 0.075  # side and back walls, above the table
DRAWER_DAMPING = 8.0  # N·s/m: a hand pull at 0.3 m/s meets 2.4 N
DRAWER_FRICTIONLOSS = 0.3  # N, so that a brushed drawer does not drift

# The handle's centre (the drawer frame) with the drawer closed; the panel's back face, where the
# carcass begins.
HANDLE_CLOSED_X = DRAWER_TRAVEL
CARCASS_FRONT = HANDLE_CLOSED_X + HANDLE_STANDOFF + PANEL_THICKNESS
DRAWER_FLOOR_TOP = DRAWER_FLOOR[1]

# Where trials put the cabinet's frame: the closed handle (HANDLE_CLOSED_X behind it) within the
# UR5e's reach with the gripper pointing down, the carcass on the table, the opened handle clear
# of the robot's base.
CABINET_REGION = ((0.25, 0.42), (-0.35, 0.35))

# Success: the demonstrator pulls the drawer DEMO_TRAVEL out; open counts from OPEN_FRACTION of the
# longest such pull.
DEMO_TRAVEL = (0.16, 0.18)  # m
OPEN_FRACTION = 0.8
OPEN_REQUIRED = OPEN_FRACTION * DEMO_TRAVEL[1]  # m
REST_SPEED = 0.01  # m/s along the slide


def _box(name: str, half, pos, mass: float, material: str, extra: str = "") -> str:
    return f"""
        <geom name="{name}" type="box" size="{mdl._f(half)}" pos="{mdl._f(pos)}" mass="{mass:.6g}"
              material="{material}" {extra}{mdl._WORLD}/>"""


def _drawer_xml() -> str:
    """The drawer body, in the cabinet frame at its closed position; geoms in its (handle) frame."""
    hx, hy, hz = HANDLE_HALF
    panel_front = HANDLE_STANDOFF
    panel_x = panel_front + PANEL_THICKNESS / 2
    box_front = panel_front + PANEL_THICKNESS  # the interior starts behind the panel
    length, half_w = DRAWER_INNER
    w = DRAWER_WALL
    z = -HANDLE_HEIGHT  # table top, in the handle frame
    floor_half_z = (DRAWER_FLOOR[1] - DRAWER_FLOOR[0]) / 2
    wall_half_z = (DRAWER_WALL_TOP - DRAWER_FLOOR[1]) / 2
    wall_z = z + DRAWER_FLOOR[1] + wall_half_z
    panel_bottom = z + DRAWER_FLOOR[0]
    panel_half_z = (-(HANDLE_HEIGHT - CABINET_HEIGHT) - panel_bottom) / 2
    # Two posts carry the bar's ends from inside the panel's top: behind and under the bar, and
    # more than a finger's half width (11 mm) to either side of the handle's centre.
    post_y = hy - 0.006
    post_x = (-hx + 0.002, panel_front + PANEL_THICKNESS / 2)  # from, to
    post_z = (-(HANDLE_HEIGHT - CABINET_HEIGHT) - 0.01, 0.0)
    post_half = ((post_x[1] - post_x[0]) / 2, 0.006, (post_z[1] - post_z[0]) / 2)
    post_centre = (sum(post_x) / 2, sum(post_z) / 2)
    geoms = [
        _box("drawer_handle", HANDLE_HALF, (0, 0, 0), 0.05, "grey", 'friction="1.0 0.01 0.0001" '),
        _box("drawer_post_l", post_half, (post_centre[0], post_y, post_centre[1]), 0.01, "grey"),
        _box("drawer_post_r", post_half, (post_centre[0], -post_y, post_centre[1]), 0.01, "grey"),
        _box(
            "drawer_panel",
            (PANEL_THICKNESS / 2, PANEL_HALF_WIDTH, panel_half_z),
            (panel_x, 0, panel_bottom + panel_half_z),
            0.15,
            "wood",
        ),
        _box(
            "drawer_floor",
            (length / 2 + w / 2, half_w + w, floor_half_z),
            (box_front + (length + w) / 2, 0, z + DRAWER_FLOOR[0] + floor_half_z),
            0.2,
            "wood",
        ),
        _box(
            "drawer_wall_l",
            (length / 2, w / 2, wall_half_z),
            (box_front + length / 2, half_w + w / 2, wall_z),
            0.05,
            "wood",
        ),
        _box(
            "drawer_wall_r",
            (length / 2, w / 2, wall_half_z),
            (box_front + length / 2, -half_w - w / 2, wall_z),
            0.05,
            "wood",
        ),
        _box(
            "drawer_wall_back",
            (w / 2, half_w + w, wall_half_z),
            (box_front + length + w / 2, 0, wall_z),
            0.05,
            "wood",
        ),
    ]
    return f"""
      <body name="drawer" pos="{HANDLE_CLOSED_X:.6g} 0 {HANDLE_HEIGHT:.6g}">
        <joint name="drawer" type="slide" axis="-1 0 0" range="0 {DRAWER_TRAVEL:.6g}"
               damping="{DRAWER_DAMPING:g}" frictionloss="{DRAWER_FRICTIONLOSS:g}" armature="0.05"/>
        {"".join(geoms)}
      </body>"""


def _cabinet_xml(name: str) -> str:
    """The cabinet, a free body named ``name`` (its frame: see the module docstring), with the
    drawer inside."""
    if name != "cabinet":
        # The drawer body and joint are named "drawer": one cabinet per scene.
        raise SimulationError(
            f"a cabinet must be named 'cabinet' (its drawer is 'drawer'), got {name!r}"
        )
    w, h, d = CABINET_WALL, CABINET_HEIGHT, CABINET_DEPTH
    half_w = CABINET_HALF_WIDTH
    cx = CARCASS_FRONT + d / 2
    side_half_z = (h - CABINET_BOTTOM - w) / 2
    side_z = CABINET_BOTTOM + side_half_z
    masses = CABINET_MASSES
    geoms = [
        _box(
            "cabinet_bottom",
            (d / 2, half_w, CABINET_BOTTOM / 2),
            (cx, 0, CABINET_BOTTOM / 2),
            masses["bottom"],
            "wood",
            'friction="1.2 0.01 0.0001" ',
        ),
        _box("cabinet_top", (d / 2, half_w, w / 2), (cx, 0, h - w / 2), masses["top"], "wood"),
        _box(
            "cabinet_side_l",
            (d / 2, w / 2, side_half_z),
            (cx, half_w - w / 2, side_z),
            masses["side"],
            "wood",
        ),
        _box(
            "cabinet_side_r",
            (d / 2, w / 2, side_half_z),
            (cx, -half_w + w / 2, side_z),
            masses["side"],
            "wood",
        ),
        _box(
            "cabinet_back",
            (w / 2, half_w - w, side_half_z),
            (CARCASS_FRONT + d - w / 2, 0, side_z),
            masses["back"],
            "wood",
        ),
    ]
    return f"""
    <body name="{name}" pos="0.35 0.2 {mdl.TABLE_TOP_Z:.6g}">
      <freejoint name="{name}"/>{"".join(geoms)}
      {_drawer_xml()}
    </body>"""


mdl.register_kind("cabinet", _cabinet_xml, rest_height=0.0)


def _handle_xy(x: float, y: float, yaw: float) -> np.ndarray:
    """Where the closed drawer's handle is, (x, y) m, for a cabinet frame at (x, y, yaw)."""
    return np.array([x + HANDLE_CLOSED_X * np.cos(yaw), y + HANDLE_CLOSED_X * np.sin(yaw)])


def _sample(
    rng: np.random.Generator,
    reverse: bool,
    reference: Mapping[str, tasks.Placement],
    area: tasks.StartArea = tasks.WORKSPACE,
) -> dict[str, tasks.Placement]:
    """A random cabinet placement: see the module docstring (Trials). The cabinet keeps its
    region whatever ``area`` (the drawer must open within reach); its yaw follows ``area``."""
    if "cabinet" not in reference:
        raise SimulationError(
            f"reference layout lacks 'cabinet'; it names {sorted(reference)}, task 'drawer' needs it"
        )
    home_y = 0.0  # the robot's home TCP is over y = 0
    demo_dy = _handle_xy(*reference["cabinet"])[1] - home_y
    if abs(demo_dy) < 1e-9:
        raise SimulationError(
            "reference layout has the drawer handle straight ahead of the robot's home (y = 0); "
            "its direction is undefined"
        )
    sign = -np.sign(demo_dy) if reverse else np.sign(demo_dy)
    (x0, x1), (y0, y1) = CABINET_REGION
    for _ in range(10_000):
        x, y = rng.uniform((x0, y0), (x1, y1))
        yaw = rng.uniform(-area.max_yaw, area.max_yaw)
        if sign * (_handle_xy(x, y, yaw)[1] - home_y) >= tasks.MIN_DIRECTION_DY:
            return {"cabinet": (float(x), float(y), float(yaw))}
    raise SimulationError("could not sample a cabinet placement")  # pragma: no cover


def drawer_opening(robot: SimRobot) -> float:
    """How far the drawer is pulled out, m (its slide joint's position)."""
    m = robot.model
    return float(robot.data.qpos[m.jnt_qposadr[m.joint("drawer").id]])


def _gripper_touches_drawer(robot: SimRobot) -> bool:
    m, data = robot.model, robot.data
    drawer = m.body("drawer").id
    fingers = {m.body(f).id for f in ("left_finger", "right_finger", "gripper")}
    for c in data.contact[: data.ncon]:
        bodies = {int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])}
        if drawer in bodies and bodies & fingers:
            return True
    return False


def _success(robot: SimRobot) -> tuple[bool, str]:
    opening = drawer_opening(robot)
    m = robot.model
    speed = abs(float(robot.data.qvel[m.jnt_dofadr[m.joint("drawer").id]]))
    handle = robot.object_pose("drawer").position
    tcp_distance = float(np.linalg.norm(robot.ee_pose().position - handle))
    problems = []
    if opening < OPEN_REQUIRED:
        problems.append(
            f"drawer open {opening * 100:.1f} cm, less than {OPEN_REQUIRED * 100:.1f} cm "
            f"({OPEN_FRACTION:.0%} of the {DEMO_TRAVEL[1] * 100:.0f} cm pull)"
        )
    if speed > REST_SPEED:
        problems.append(f"drawer still sliding ({speed:.3f} m/s)")
    touching = ["the gripper still touches the drawer"] if _gripper_touches_drawer(robot) else []
    problems += tasks.release_problems(
        robot,
        [(tcp_distance, "the handle")],
        tilted=("the cabinet", robot.object_pose("cabinet").quaternion),
        also=touching,
    )
    return tasks.verdict(
        problems,
        (
            f"drawer open {opening * 100:.1f} cm (≥ {OPEN_REQUIRED * 100:.1f} cm), gripper open, "
            f"TCP {tcp_distance * 100:.1f} cm from the handle"
        ),
    )


# A task declaration: keyword data, alike in every scene by nature.
tasks.register_task(
    tasks.TaskSpec(
        name="drawer",
        target="drawer",
        goal="cabinet",
        objects=(("cabinet", "cabinet"),),
        # The cabinet to the left (+y) of the robot's home: the reach goes towards +y.
        default_layout=(("cabinet", (0.33, 0.2, 0.0)),),
        description="grasp the handle and pull the drawer open along its slide",
        reactive_moves=(("reach", "goal", 0.4), ("retreat", "goal", 0.5)),
        tracked=("drawer",),
        sampler=_sample,
        regions=(("cabinet", CABINET_REGION),),
    ),
    _success,
)
