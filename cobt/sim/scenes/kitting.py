"""Kitting (design §10): three pieces onto a kit tray, composed from three pick-and-place skills.

Objects. ``cube``: the 4 cm pick-and-place cube (kind ``cube``). ``cylinder``: 4 cm across, 5 cm
tall, 50 g. ``block``: 3 × 3 cm, 5 cm tall, 40 g. Each piece's frame is its centre, where the hand
grasps it; all have the cube's friction. ``kit_tray``: a 2 kg tray, inner floor
2·KIT_TRAY_INNER_HALF (26 × 14 cm), 3 cm walls; its frame is the centre of the floor's top, z up.
The kit's places (SLOTS) are a row along the tray's x axis, 7 cm apart: open fingers closing along
the tray's y axis (how the composite places a piece) clear the neighbours and the walls.

Tasks. ``kit_cube``, ``kit_cylinder``, ``kit_block``: one piece and the tray; the demonstration
(cobt.sim.demonstrators.kitting) carries the piece towards −y into the tray, near its centre. Success:
the piece's centre inside the tray's inner floor, resting on it (within FLOOR_TOLERANCE of its
half height), the tray upright, the piece at rest, the gripper open, the TCP more than
tasks.TCP_CLEARANCE from the piece. ``kitting``: all three pieces and the tray, never
demonstrated: its skill is composed from the three single-piece skills and a goal scene captured
from ``goal_arrangement`` (``cobt scene capture kitting``: the pieces dropped onto their SLOTS).
Success (design §10): each piece within PLACE_TOLERANCE (2 cm) of its place (its slot, at rest
height on the floor), every piece at rest, the tray upright, the gripper open and the TCP clear of
every piece.

Trials place the pieces at random in the workspace, each at least PIECE_SEPARATION from the
others and FINGER_CLEARANCE outside the tray's outline (an open finger reaches 5.4 cm from the
TCP), and the tray so that its whole inner floor lies in the workspace.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING

import numpy as np

from ...errors import SimulationError
from ...geometry import Pose, quat_from_yaw
from .. import model as mdl
from .. import tasks

if TYPE_CHECKING:
    from ..robot import SimRobot

CYLINDER_RADIUS = 0.02  # m
CYLINDER_HALF_HEIGHT = 0.025  # m
CYLINDER_MASS = 0.05  # kg
BLOCK_HALF = (0.015, 0.015, 0.025)  # m
BLOCK_MASS = 0.04  # kg
KIT_TRAY_INNER_HALF = (0.13, 0.07)  # m, x y of the inner floor
KIT_TRAY_WALL = 0.01  # m
KIT_TRAY_WALL_HEIGHT = 0.03  # m above the floor
KIT_TRAY_BASE = 0.01  # m
KIT_TRAY_MASS = 2.0  # kg

TRAY = "kit_tray"
PIECES = ("cube", "cylinder", "block")
PIECE_KIND = {"cube": "cube", "cylinder": "kit_cylinder", "block": "kit_block"}
# Each piece's centre above the tray floor (or the table) when it stands on it.
PIECE_HALF_HEIGHT = {
    "cube": mdl.CUBE_HALF,
    "cylinder": CYLINDER_HALF_HEIGHT,
    "block": BLOCK_HALF[2],
}
# The kit's places: (x, y) m in the tray frame.
SLOTS = {"block": (0.07, 0.0), "cube": (0.0, 0.0), "cylinder": (-0.07, 0.0)}

PLACE_TOLERANCE = 0.02  # m, design §10
FLOOR_TOLERANCE = 0.005  # m
PIECE_SEPARATION = 0.13  # m between pieces' frames at the start of a trial
FINGER_CLEARANCE = 0.075  # m between a piece's frame and the tray's outline at the start
ARRANGEMENT_JITTER = 0.003  # m, a captured arrangement's pieces lie this close to their slots
ARRANGEMENT_YAW_JITTER = np.radians(3.0)  # rad
SETTLE_S = 1.0  # s of physics after arranging, before the poses are read


def _cylinder_xml(name: str) -> str:
    size = f"{CYLINDER_RADIUS} {CYLINDER_HALF_HEIGHT}"
    look = f'mass="{CYLINDER_MASS}" rgba="0.2 0.6 0.3 1"'
    return mdl.free_body_xml(
        name, 0.45, 0.2, CYLINDER_HALF_HEIGHT, f'type="cylinder" size="{size}" {look}'
    )


def _block_xml(name: str) -> str:
    look = f'mass="{BLOCK_MASS}" rgba="0.9 0.75 0.1 1"'
    return mdl.free_body_xml(
        name, 0.45, 0.2, BLOCK_HALF[2], f'type="box" size="{mdl._f(BLOCK_HALF)}" {look}'
    )


def _kit_tray_xml(name: str) -> str:
    return mdl.open_box_xml(
        name,
        KIT_TRAY_INNER_HALF,
        KIT_TRAY_WALL,
        KIT_TRAY_WALL_HEIGHT,
        KIT_TRAY_BASE,
        KIT_TRAY_MASS,
        0.12,
        (0.45, -0.2, mdl.TABLE_TOP_Z + KIT_TRAY_BASE),
    )


mdl.register_kind("kit_cylinder", _cylinder_xml, CYLINDER_HALF_HEIGHT)
mdl.register_kind("kit_block", _block_xml, BLOCK_HALF[2])
mdl.register_kind("kit_tray", _kit_tray_xml, KIT_TRAY_BASE)


# --- trial placements -------------------------------------------------------------------------


def _outline_gap(piece_xy: np.ndarray, tray: tuple[float, float, float]) -> float:
    """Distance (m) from a point to the tray's outer outline (0 inside it)."""
    x, y, yaw = tray
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = piece_xy[0] - x, piece_xy[1] - y
    local = np.abs([c * dx + s * dy, -s * dx + c * dy])
    half = np.array(KIT_TRAY_INNER_HALF) + KIT_TRAY_WALL
    return float(np.linalg.norm(np.maximum(local - half, 0.0)))


def layout_ok(
    placements: Mapping[str, tuple[float, float, float]], moved: str | None = None
) -> bool:
    """True when every piece is clear of the tray and of the other pieces (trial start rules);
    with ``moved``, only the rules that involve that object (a reactive move: the pieces already
    in the tray stay there)."""
    names = [n for n in placements if n != TRAY]
    xy = {n: np.array(placements[n][:2]) for n in names}
    if TRAY in placements:
        checked = names if moved is None or moved == TRAY else [moved]
        if any(_outline_gap(xy[n], placements[TRAY]) < FINGER_CLEARANCE for n in checked):
            return False
    return all(
        np.linalg.norm(xy[a] - xy[b]) >= PIECE_SEPARATION
        for i, a in enumerate(names)
        for b in names[i + 1 :]
        if moved is None or moved in (a, b)
    )


def _tray_in_area(tray: tuple[float, float, float], area: tasks.StartArea) -> bool:
    x, y, yaw = tray
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    hx, hy = KIT_TRAY_INNER_HALF
    corners = (
        np.array([x, y])
        + np.array([[sx * hx, sy * hy] for sx in (-1, 1) for sy in (-1, 1)]) @ rot.T
    )
    return bool(
        np.all(
            (corners[:, 0] >= area.x[0])
            & (corners[:, 0] <= area.x[1])
            & (corners[:, 1] >= area.y[0])
            & (corners[:, 1] <= area.y[1])
        )
    ) and all(area.reachable(*c) for c in corners)


def _sampler(pieces: tuple[str, ...], directed: bool):
    """A TaskSpec.sampler placing the tray and ``pieces``; ``directed``: the tray lies towards
    −y of the one piece as in the demonstration (+y when reversed)."""

    def sample(
        rng: np.random.Generator, reverse: bool, reference, area: tasks.StartArea = tasks.WORKSPACE
    ) -> dict[str, tuple[float, float, float]]:
        lo, hi, max_yaw = area.lower, area.upper, area.max_yaw
        sign = 1.0
        if directed:
            demo_dy = reference[TRAY][1] - reference[pieces[0]][1]
            sign = -np.sign(demo_dy) if reverse else np.sign(demo_dy)
        for _ in range(20_000):
            tray = (*rng.uniform(lo, hi), rng.uniform(-max_yaw, max_yaw))
            if not _tray_in_area(tray, area):
                continue
            layout: dict[str, tuple[float, float, float]] = {
                TRAY: (float(tray[0]), float(tray[1]), float(tray[2]))
            }
            for name in pieces:
                x, y = (float(v) for v in rng.uniform(lo, hi))
                layout[name] = (x, y, float(rng.uniform(-max_yaw, max_yaw)))
            if directed and sign * (tray[1] - layout[pieces[0]][1]) < tasks.MIN_DIRECTION_DY:
                continue
            if layout_ok(layout) and all(area.reachable(*layout[n][:2]) for n in pieces):
                return layout
        raise SimulationError(
            f"could not place the kit tray and {', '.join(pieces)} in the workspace"
        )  # pragma: no cover

    return sample


# --- success ----------------------------------------------------------------------------------


def _common_problems(robot: SimRobot, pieces: tuple[str, ...]) -> list[str]:
    tcp = robot.ee_pose().position
    gaps = [
        (float(np.linalg.norm(tcp - robot.object_pose(n).position)), f"the {n}") for n in pieces
    ]
    return tasks.release_problems(
        robot, gaps, tilted=("the kit tray", robot.object_pose(TRAY).quaternion), moving=pieces
    )


def _in_tray_success(piece: str):
    def check(robot: SimRobot) -> tuple[bool, str]:
        local = robot.object_pose(piece).relative_to(robot.object_pose(TRAY)).position
        hx, hy = KIT_TRAY_INNER_HALF
        half = PIECE_HALF_HEIGHT[piece] * robot.size(piece)
        problems = []
        if abs(local[0]) > hx or abs(local[1]) > hy:
            problems.append(
                f"{piece} centre ({local[0]:+.3f}, {local[1]:+.3f}) m in the tray "
                f"frame is outside the inner floor ±{hx:.3f} × ±{hy:.3f} m"
            )
        elif abs(local[2] - half) > FLOOR_TOLERANCE:
            problems.append(
                f"{piece} centre is {local[2]:.3f} m above the tray floor, not standing "
                f"on it ({half:.3f} m)"
            )
        problems += _common_problems(robot, (piece,))
        return tasks.verdict(
            problems,
            (
                f"{piece} resting in the kit tray at ({local[0]:+.3f}, "
                f"{local[1]:+.3f}) m from its centre, gripper open"
            ),
        )

    return check


def place_of(piece: str, tray: Pose, size: float = 1.0) -> np.ndarray:
    """Where ``piece``'s centre belongs in the kit (base frame, m), for the tray at ``tray`` and
    the piece ``size`` times its nominal size."""
    x, y = SLOTS[piece]
    return tray.compose(Pose.of([x, y, PIECE_HALF_HEIGHT[piece] * size])).position


def _kitting_success(robot: SimRobot) -> tuple[bool, str]:
    tray = robot.object_pose(TRAY)
    problems, offs = [], []
    for piece in PIECES:
        off = float(
            np.linalg.norm(
                robot.object_pose(piece).position - place_of(piece, tray, robot.size(piece))
            )
        )
        offs.append(f"{piece} {off * 100:.1f} cm")
        if off > PLACE_TOLERANCE:
            problems.append(
                f"{piece} is {off * 100:.1f} cm from its place in the kit "
                f"(tolerance {PLACE_TOLERANCE * 100:.0f} cm)"
            )
    problems += _common_problems(robot, PIECES)
    return tasks.verdict(
        problems, "every kit piece at its place: " + ", ".join(offs) + "; gripper open"
    )


# --- the goal arrangement (cobt scene capture) ------------------------------------------------


def _arrangement(task: str, pieces: tuple[str, ...]):
    def arrange(rng: np.random.Generator) -> dict[str, Pose]:
        from ..robot import SimRobot

        spec = tasks.get_task(task)
        layout = spec.layout()
        x, y, yaw = layout[TRAY]
        layout[TRAY] = (
            x + rng.uniform(-0.02, 0.02),
            y + rng.uniform(-0.02, 0.02),
            yaw + rng.uniform(-0.1, 0.1),
        )
        robot = SimRobot(task, placements=layout, seed=int(rng.integers(1 << 30)))
        tray = robot.object_pose(TRAY)
        for piece in pieces:
            sx, sy = SLOTS[piece] if len(pieces) > 1 else (0.0, 0.0)
            jitter = rng.uniform(-ARRANGEMENT_JITTER, ARRANGEMENT_JITTER, 2)
            pose = tray.compose(
                Pose.of(
                    [sx + jitter[0], sy + jitter[1], PIECE_HALF_HEIGHT[piece] + 0.001],
                    quat_from_yaw(rng.uniform(-ARRANGEMENT_YAW_JITTER, ARRANGEMENT_YAW_JITTER)),
                )
            )
            # Set 1 mm above the floor, the piece settles onto it.
            tasks.set_free_pose(robot, piece, pose)
        return tasks.settled_poses(robot, SETTLE_S)

    return arrange


# --- the tasks --------------------------------------------------------------------------------

_DEMO_LAYOUT = {TRAY: (0.45, -0.2, 0.0)}
_PIECE_START = {
    "cube": (0.45, 0.22, 0.0),
    "cylinder": (0.42, 0.22, 0.0),
    "block": (0.48, 0.22, 0.0),
}

for _piece in PIECES:
    _task = f"kit_{_piece}"
    tasks.register_task(
        tasks.TaskSpec(
            name=_task,
            target=_piece,
            goal=TRAY,
            objects=((_piece, PIECE_KIND[_piece]), (TRAY, "kit_tray")),
            default_layout=((_piece, _PIECE_START[_piece]), (TRAY, _DEMO_LAYOUT[TRAY])),
            description=f"pick the {_piece} and place it in the kit tray (one piece of kitting)",
            sampler=_sampler((_piece,), directed=True),
        ),
        _in_tray_success(_piece),
    )
    tasks.register_goal_arrangement(_task, _arrangement(_task, (_piece,)))

tasks.register_task(
    tasks.TaskSpec(
        name="kitting",
        target="cube",
        goal=TRAY,
        objects=(*((p, PIECE_KIND[p]) for p in PIECES), (TRAY, "kit_tray")),
        default_layout=(
            ("cube", (0.32, 0.05, 0.0)),
            ("cylinder", (0.55, 0.12, 0.0)),
            ("block", (0.35, 0.3, 0.0)),
            (TRAY, (0.45, -0.22, 0.0)),
        ),
        description="place the cube, the cylinder and the block at their places in the kit tray "
        "(composed from kit_cube, kit_cylinder and kit_block)",
        sampler=_sampler(PIECES, directed=False),
        carried=PIECES,
    ),
    _kitting_success,
)
tasks.register_goal_arrangement("kitting", _arrangement("kitting", PIECES))
