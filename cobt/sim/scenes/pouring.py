"""The pouring task: grasp a light cup holding ~20 small balls and pour them into a wide bowl.

Objects. ``cup`` (kind "cup"): a 6 cm square cup of box geoms, 7.5 cm tall, open at the top; its
frame sits on the cup's axis GRASP_HEIGHT above its bottom, where the fingertip pads of a top grasp
take hold, so the end effector is at the target's frame origin while it holds the cup. It holds
N_BALLS free spheres (the cup's contents, bodies named ``cup/ball_k``; they are not tracked
objects) that move with the cup whenever it is placed. ``bowl`` (kind "bowl"): a heavy square bowl
with a 13 cm inner floor and 3 cm walls. Its frame lies on its inner floor, BOWL_FRAME_X from
the centre towards its +x wall, on the side where the cup is set down: the hand then approaches the
bowl's frame while it tips the cup back and sets it down beside that wall, and the generic rule for
an action's relative object (design §7) picks the bowl for that action.

Success (design §10): at least SUCCESS_FRACTION of the balls inside the bowl (centre within the
inner floor bounds and below the wall tops, in the bowl frame) and out of the cup, the cup set
down beside the bowl (its centre not over the bowl's inner floor), the bowl standing upright, the
gripper open and the tool centre point at least TCP_CLEARANCE from the cup's frame. A full cup set
down in the bowl fails: its balls are in the bowl's footprint, but in the cup.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from ...geometry import Pose, quat_to_matrix
from ...robot import Symmetry
from .. import model as mdl
from ..model import _WORLD, _f
from ..tasks import carry_task, register_task, release_problems, verdict

if TYPE_CHECKING:
    from ..robot import SimRobot

CUP_HALF = 0.028  # m, half the outer width
CUP_HEIGHT = 0.075  # m
CUP_WALL = 0.004  # m
CUP_FLOOR = 0.005  # m
CUP_MASS = 0.03  # kg, walls and floor together
GRASP_HEIGHT = 0.055  # m above the cup's bottom: the frame origin, where a top grasp holds it

N_BALLS = 20
BALL_RADIUS = 0.0045  # m
BALL_MASS = 0.0015  # kg
BALL_GRID = (3, 4, 2)  # the balls start in layers on the cup floor: rows × columns × layers
BALL_PITCH = 0.0105  # m between ball centres at the start

BOWL_INNER_HALF = 0.065  # m, half the inner floor's side
BOWL_WALL = 0.006  # m
BOWL_WALL_HEIGHT = 0.03  # m above the bowl floor
BOWL_FRAME_X = 0.06  # m from the inner floor's centre towards the +x wall: the bowl's frame origin
BOWL_BASE_THICKNESS = 0.01  # m
BOWL_MASS = 1.5  # kg: heavy, so that a passing cup or the falling balls do not push it

SUCCESS_FRACTION = 0.8  # of the balls, inside the bowl
TCP_CLEARANCE = 0.05  # m between the TCP and the cup's frame
# The cup's default position in its MJCF (the balls are written relative to it); SimRobot places
# it, and the balls with it, at the layout's placement.
_CUP_DEFAULT = np.array([0.45, 0.22, mdl.TABLE_TOP_Z + GRASP_HEIGHT])


def ball_body(cup: str, k: int) -> str:
    """The body name of ball ``k`` of the cup named ``cup`` (a loose body of it, see SimRobot)."""
    return f"{cup}/ball_{k}"


def ball_offsets() -> np.ndarray:
    """(N_BALLS, 3) m, the balls' start positions in the cup frame: one layer on its floor."""
    rows, cols, layers = BALL_GRID
    xs = (np.arange(rows) - (rows - 1) / 2) * BALL_PITCH
    ys = (np.arange(cols) - (cols - 1) / 2) * BALL_PITCH
    zs = CUP_FLOOR + BALL_RADIUS + 0.0005 - GRASP_HEIGHT + np.arange(layers) * BALL_PITCH
    grid = np.array([(x, y, z) for z in zs for x in xs for y in ys])
    return grid[:N_BALLS]


def _cup_xml(name: str) -> str:
    h, w, f = CUP_HALF, CUP_WALL, CUP_FLOOR
    bottom = -GRASP_HEIGHT  # the cup's bottom in its frame
    wall_half_z = (CUP_HEIGHT - f) / 2
    wall_z = bottom + f + wall_half_z
    parts = [
        ("floor", (h, h, f / 2), (0, 0, bottom + f / 2)),
        ("wall_px", (w / 2, h, wall_half_z), (h - w / 2, 0, wall_z)),
        ("wall_nx", (w / 2, h, wall_half_z), (-h + w / 2, 0, wall_z)),
        ("wall_py", (h - w, w / 2, wall_half_z), (0, h - w / 2, wall_z)),
        ("wall_ny", (h - w, w / 2, wall_half_z), (0, -h + w / 2, wall_z)),
    ]
    volumes = [np.prod(size) for _, size, _ in parts]
    geoms = "".join(
        f"""
      <geom name="{name}_{part}" type="box" size="{_f(size)}" pos="{_f(pos)}"
            mass="{CUP_MASS * v / sum(volumes):.6g}" material="blue" friction="0.8 0.01 0.0001" {_WORLD}/>"""
        for (part, size, pos), v in zip(parts, volumes, strict=True)
    )
    balls = "".join(
        f"""
    <body name="{ball_body(name, k)}" pos="{_f(_CUP_DEFAULT + offset)}">
      <freejoint name="{ball_body(name, k)}"/>
      <geom name="{ball_body(name, k)}" type="sphere" size="{BALL_RADIUS:g}" mass="{BALL_MASS:g}"
            material="red" friction="0.5 0.005 0.0001" {_WORLD}/>
    </body>"""
        for k, offset in enumerate(ball_offsets())
    )
    return f"""
    <body name="{name}" pos="{_f(_CUP_DEFAULT)}">
      <freejoint name="{name}"/>{geoms}
    </body>{balls}"""


def _bowl_xml(name: str) -> str:
    # The floor's centre lies at −BOWL_FRAME_X along the frame's x axis.
    return mdl.open_box_xml(
        name,
        (BOWL_INNER_HALF, BOWL_INNER_HALF),
        BOWL_WALL,
        BOWL_WALL_HEIGHT,
        BOWL_BASE_THICKNESS,
        BOWL_MASS,
        0.1,
        (0.45, -0.2, mdl.TABLE_TOP_Z + BOWL_BASE_THICKNESS),
        -BOWL_FRAME_X,
    )


mdl.register_kind("cup", _cup_xml, GRASP_HEIGHT)
# Square: the same from each of its four sides, about its floor's centre (cobt.symmetry).
mdl.register_kind(
    "bowl", _bowl_xml, BOWL_BASE_THICKNESS, Symmetry(4, np.array([-BOWL_FRAME_X, 0.0, 0.0]))
)


def bowl_centre(bowl: Pose) -> np.ndarray:
    """(3,) m, the centre of the inner floor of a bowl whose frame is at ``bowl``."""
    return bowl.position - quat_to_matrix(bowl.quaternion)[:, 0] * BOWL_FRAME_X


def balls_in_bowl(robot: SimRobot, cup: str = "cup", bowl: str = "bowl") -> int:
    """How many of the cup's balls lie inside the bowl and out of the cup: centre within the
    bowl's inner floor bounds (x, y in the bowl frame) and below its wall tops, and not inside the
    cup (a cup full of balls standing in the bowl has poured nothing)."""
    frame, cup_frame = robot.object_pose(bowl), robot.object_pose(cup)
    rot, cup_rot = quat_to_matrix(frame.quaternion), quat_to_matrix(cup_frame.quaternion)
    s = robot.size(cup)  # a cell's cup may be larger or smaller
    inside = 0
    for k in range(N_BALLS):
        position = robot.data.xpos[robot.model.body(ball_body(cup, k)).id]
        local = rot.T @ (position - frame.position) + [BOWL_FRAME_X, 0.0, 0.0]
        in_cup = cup_rot.T @ (position - cup_frame.position)
        if (
            max(abs(in_cup[0]), abs(in_cup[1])) <= (CUP_HALF - CUP_WALL) * s
            and -GRASP_HEIGHT * s <= in_cup[2] <= (CUP_HEIGHT - GRASP_HEIGHT) * s
        ):
            continue
        if max(abs(local[0]), abs(local[1])) <= BOWL_INNER_HALF and local[2] <= BOWL_WALL_HEIGHT:
            inside += 1
    return inside


def cup_in_bowl(robot: SimRobot, cup: str = "cup", bowl: str = "bowl") -> bool:
    """Whether the cup's centre stands over the bowl's inner floor (it must end beside it)."""
    frame = robot.object_pose(bowl)
    local = quat_to_matrix(frame.quaternion).T @ (robot.object_pose(cup).position - frame.position)
    return max(abs(local[0] + BOWL_FRAME_X), abs(local[1])) <= BOWL_INNER_HALF


def _pouring_success(robot: SimRobot) -> tuple[bool, str]:
    """Requires: ≥ SUCCESS_FRACTION of the balls in the bowl and out of the cup, the cup set down
    beside the bowl (not in it), the bowl upright, the gripper open and the TCP clear of the cup."""
    inside = balls_in_bowl(robot)
    tcp_distance = float(
        np.linalg.norm(robot.ee_pose().position - robot.object_pose("cup").position)
    )
    problems = []
    if inside < SUCCESS_FRACTION * N_BALLS:
        problems.append(
            f"only {inside} of {N_BALLS} balls are in the bowl "
            f"(needs {int(np.ceil(SUCCESS_FRACTION * N_BALLS))})"
        )
    if cup_in_bowl(robot):
        problems.append("the cup stands in the bowl")
    problems += release_problems(
        robot,
        [(tcp_distance, "the cup")],
        tilted=("the bowl", robot.object_pose("bowl").quaternion),
        clearance=TCP_CLEARANCE,
    )
    return verdict(
        problems,
        (
            f"{inside} of {N_BALLS} balls in the bowl, gripper open, TCP {tcp_distance * 100:.1f} cm "
            "from the cup"
        ),
    )


register_task(
    carry_task(
        "pouring",
        ("cup", "cup"),
        ("bowl", "bowl"),
        f"pour the {N_BALLS} balls of the cup into the bowl and set the cup down beside it",
        # The cup moves while the hand reaches for it, the bowl while the cup is carried to it.
        reactive_moves=(("reach", "target", 0.4), ("transport", "goal", 0.3)),
    ),
    _pouring_success,
)
