"""The erasing task (design §10): grasp a duster and wipe the marked strip of a whiteboard.

Objects. ``duster``: a wooden block 5 × 12 cm with a square knob (30 mm, well inside the gripper's
85 mm stroke) on top, and a felt pad underneath on a short spring (a sprung sanding block): pressed
a few millimetres onto the board, the pad pushes back with a few newtons, so that a hand guiding the
duster a little too low or a little too high still wipes, and the grasp never slips. Its frame is the
knob's grasp point (where the TCP sits when the hand holds it), z up; x is the wiping direction
(the pad's 5 cm side), y the pad's long side. ``board``: a heavy whiteboard panel, 28 × 16 cm,
lying on the table; its frame is the centre of its top face. The marked strip (a visual geom,
STRIP_X × STRIP_Y in the board's frame) lies along the board's x axis, from the half nearer the
robot to just past the centre: a wipe pushes away from the robot and ends near the board's frame,
so that the wiping motion approaches the board (its relative object, design §7).

Wiping needs history, so a WipeTracker observes the physics (TaskSpec.observers): a grid of
CELL-sized cells over the strip, in the board's frame; every TRACK_EVERY steps, while the pad
touches the board, every cell whose centre lies under the pad's footprint counts as wiped.

Success, from the physics state and that history: at least WIPED_FRACTION of the strip's cells
wiped; the duster at rest (below tasks.REST_SPEED and tasks.REST_ANGULAR_SPEED); the gripper open
(closedness below tasks.OPEN_BELOW) and the TCP more than TCP_CLEARANCE from the duster's grasp
point (the hand has let go and moved off).

Layout: duster at +y, board at −y, about 40 cm apart, as in pick-and-place. Reactive trials move
the duster while the hand reaches for it and the board while the duster is carried to it (the tree
follows the moved object). Frames are kept TRIAL_SEPARATION apart so that a duster never starts on
the board.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from .. import model as mdl
from .. import tasks

if TYPE_CHECKING:
    from ..robot import SimRobot

# The duster, bottom to top: felt pad, wooden block, knob. Half sizes (x, y, z), metres.
FELT_HALF = (0.025, 0.06, 0.004)
BLOCK_HALF = (0.025, 0.06, 0.01)
KNOB_HALF = (0.015, 0.015, 0.02)
GRASP_ABOVE_BLOCK = 0.024  # m, knob grasp point above the block's top: fingertips clear it by 11 mm
# m, the duster's frame (the grasp point) above the felt's underside when the pad is extended.
GRASP_HEIGHT = 2 * FELT_HALF[2] + 2 * BLOCK_HALF[2] + GRASP_ABOVE_BLOCK
FELT_MASS, BLOCK_MASS, KNOB_MASS = 0.02, 0.1, 0.03  # kg
FELT_FRICTION = 0.6  # felt on a whiteboard: MuJoCo takes the larger of two geoms' frictions
# The pad's spring: preloaded so that the duster's own weight (1.3 N) does not compress it; pressed
# PRESS_DEPTH it pushes with ~5 N, far below what the finger pads' friction holds (2 × 30 N × 1.5).
# The long, soft travel keeps the felt on the board when a replayed wipe runs some millimetres
# higher or lower than the demonstrated one (the duster sits a little differently in each grasp).
FELT_TRAVEL = 0.02  # m, how far the pad can be pushed into the block
FELT_STIFFNESS = 300.0  # N/m
FELT_PRELOAD = 0.006  # m of spring compression at full extension (1.8 N)
FELT_DAMPING = 5.0  # N·s/m
PRESS_DEPTH = 0.011  # m, how far below contact height a hand guides the duster to wipe

BOARD_HALF = (0.14, 0.08, 0.006)  # m, half sizes of the panel
BOARD_MASS = 3.0  # kg: heavy, so that the wiping felt (~4 N of drag) does not push it
BOARD_FRICTION = 0.4
# The marked strip in the board's frame, metres: from the near half to just past the centre.
STRIP_X = (-0.115, 0.05)
STRIP_Y = (-0.035, 0.035)
CELL = 0.005  # m, side of a tracked cell
TRACK_EVERY = 5  # physics steps between two looks at the contacts (10 ms: ≤ 3 mm of wiping)

WIPED_FRACTION = 0.9
TCP_CLEARANCE = 0.05  # m between the TCP and the duster's grasp point: e = not_near
# m between the duster's and the board's frames in trials: the board's half diagonal (16.1 cm) and
# the duster's (6.5 cm), less what the ±30° yaws and a 10 cm |Δy| leave impossible, plus 1 cm.
TRIAL_SEPARATION = 0.24


def _duster_xml(name: str) -> str:
    fz, bz, kz = FELT_HALF[2], BLOCK_HALF[2], KNOB_HALF[2]
    block_z = 2 * fz + bz - GRASP_HEIGHT  # block centre in the frame (the grasp point)
    knob_z = 2 * fz + 2 * bz + kz - GRASP_HEIGHT
    felt_z = fz - GRASP_HEIGHT
    return f"""
    <body name="{name}" pos="0.45 0.22 {mdl.TABLE_TOP_Z + GRASP_HEIGHT:.6g}">
      <freejoint name="{name}"/>
      <geom name="{name}_block" type="box" size="{mdl._f(BLOCK_HALF)}" pos="0 0 {block_z:.6g}"
            mass="{BLOCK_MASS}" material="wood" friction="0.6 0.01 0.0001" {mdl._WORLD}/>
      <geom name="{name}_knob" type="box" size="{mdl._f(KNOB_HALF)}" pos="0 0 {knob_z:.6g}"
            mass="{KNOB_MASS}" material="red" friction="0.8 0.01 0.0001" {mdl._WORLD}/>
      <body name="{name}_felt" pos="0 0 {felt_z:.6g}">
        <joint name="{name}_felt" type="slide" axis="0 0 1" range="0 {FELT_TRAVEL:g}"
               stiffness="{FELT_STIFFNESS:g}" springref="{-FELT_PRELOAD:g}" damping="{FELT_DAMPING:g}"
               solreflimit="0.004 1"/>
        <geom name="{name}_felt" type="box" size="{mdl._f(FELT_HALF)}" mass="{FELT_MASS}"
              rgba="0.3 0.3 0.32 1" friction="{FELT_FRICTION:g} 0.01 0.0001" {mdl._WORLD}/>
      </body>
    </body>"""


def _board_xml(name: str) -> str:
    hz = BOARD_HALF[2]
    strip_half = ((STRIP_X[1] - STRIP_X[0]) / 2, (STRIP_Y[1] - STRIP_Y[0]) / 2, 0.0003)
    strip_centre = ((STRIP_X[1] + STRIP_X[0]) / 2, (STRIP_Y[1] + STRIP_Y[0]) / 2, 0.0003)
    return f"""
    <body name="{name}" pos="0.45 -0.2 {mdl.TABLE_TOP_Z + 2 * hz:.6g}">
      <freejoint name="{name}"/>
      <geom name="{name}" type="box" size="{mdl._f(BOARD_HALF)}" pos="0 0 {-hz:.6g}"
            mass="{BOARD_MASS}" rgba="0.94 0.95 0.96 1" friction="{BOARD_FRICTION:g} 0.01 0.0001"
            {mdl._WORLD}/>
      <geom name="{name}_strip" type="box" size="{mdl._f(strip_half)}" pos="{mdl._f(strip_centre)}"
            rgba="0.15 0.3 0.85 1" {mdl._VISUAL}/>
    </body>"""


mdl.register_kind("duster", _duster_xml, GRASP_HEIGHT)
mdl.register_kind("whiteboard", _board_xml, 2 * BOARD_HALF[2])


def strip_cells() -> np.ndarray:
    """Centres (M, 2) of the strip's cells in the board's frame, metres."""
    xs = np.arange(STRIP_X[0] + CELL / 2, STRIP_X[1], CELL)
    ys = np.arange(STRIP_Y[0] + CELL / 2, STRIP_Y[1], CELL)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    return np.column_stack([gx.ravel(), gy.ravel()])


class WipeTracker:
    """Which cells of the board's strip the duster's felt has wiped (a SimRobot observer).

    ``wiped`` (M,) bool per cell of :func:`strip_cells`. Called after every physics step; it looks
    every TRACK_EVERY steps: while a contact joins the felt and the board, each cell whose centre
    lies under the felt's footprint (its x–y rectangle, in the felt's frame) is wiped.
    """

    def __init__(self, robot: SimRobot, duster: str = "duster", board: str = "board"):
        self.model, self.data = robot.model, robot.data
        self._felt = self.model.geom(f"{duster}_felt").id
        # The felt as built (a cell may scale the duster), m: half its length and width.
        self._felt_half = self.model.geom_size[self._felt][:2].copy()
        self._board = self.model.geom(board).id
        self._board_body = self.model.body(board).id
        cells = strip_cells()
        self.cells = cells
        # Cell centres on the board's top face, in the board body's frame (homogeneous rows).
        self._local = np.column_stack([cells, np.zeros(len(cells))])
        self.wiped = np.zeros(len(cells), bool)
        self._steps = 0

    @property
    def fraction(self) -> float:
        """Share of the strip's cells wiped so far, 0 … 1."""
        return float(self.wiped.mean())

    def touching(self) -> bool:
        """Whether the felt touches the board now."""
        pairs = self.data.contact.geom
        if len(pairs) == 0:
            return False
        felt, board = self._felt, self._board
        return bool(
            np.any(
                ((pairs[:, 0] == felt) & (pairs[:, 1] == board))
                | ((pairs[:, 0] == board) & (pairs[:, 1] == felt))
            )
        )

    def look(self) -> None:
        """Mark the cells under the felt if it touches the board."""
        if not self.touching():
            return
        d = self.data
        board_rot = d.xmat[self._board_body].reshape(3, 3)
        world = d.xpos[self._board_body] + self._local @ board_rot.T
        felt_rot = d.geom_xmat[self._felt].reshape(3, 3)
        in_felt = (world - d.geom_xpos[self._felt]) @ felt_rot
        fx, fy = self._felt_half
        under = (np.abs(in_felt[:, 0]) <= fx) & (np.abs(in_felt[:, 1]) <= fy)
        self.wiped |= under

    def __call__(self) -> None:
        self._steps += 1
        if self._steps % TRACK_EVERY == 0:
            self.look()


def _erasing_success(robot: SimRobot) -> tuple[bool, str]:
    tracker = robot.observers["wiping"]
    fraction = tracker.fraction  # type: ignore[attr-defined]  # the wiping observer (WipeTracker)
    tcp_distance = float(
        np.linalg.norm(robot.ee_pose().position - robot.object_pose("duster").position)
    )
    problems = []
    if fraction < WIPED_FRACTION:
        problems.append(
            f"only {100 * fraction:.0f} % of the marked strip wiped (needs {100 * WIPED_FRACTION:.0f} %)"
        )
    problems += tasks.release_problems(
        robot,
        [(tcp_distance, "the duster's grasp point")],
        moving=("duster",),
        clearance=TCP_CLEARANCE,
    )
    return tasks.verdict(
        problems,
        (
            f"{100 * fraction:.0f} % of the marked strip wiped, duster resting, gripper open, "
            f"TCP {tcp_distance * 100:.1f} cm away"
        ),
    )


tasks.register_task(
    tasks.carry_task(
        "erasing",
        ("duster", "duster"),
        ("board", "whiteboard"),
        "grasp the duster and wipe the marked strip of the whiteboard",
        reactive_moves=(("reach", "target", 0.4), ("transport", "goal", 0.3)),
        min_separation=TRIAL_SEPARATION,
        observers=(("wiping", WipeTracker),),
    ),
    _erasing_success,
)
