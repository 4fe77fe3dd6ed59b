"""The kitting demonstrations: one pick-and-place per piece (tasks ``kit_cube``, ``kit_cylinder``,
``kit_block``), each carrying its piece into the kit tray near the tray's centre.

The script is the pick-and-place expert's (cobt.sim.recorder): reach over the piece and down to its
centre from above, rest while the gripper closes, lift-carry-lower in one motion to just above the
tray floor, rest while it opens, retreat upwards; speeds, pauses, paths and the whole length drawn
from the seed. Novice mistakes are not modelled here.
"""

from __future__ import annotations

import numpy as np

from ...geometry import Pose
from .. import model as mdl
from .. import recorder as rec
from ..recorder import Move, Plan
from ..robot import SimRobot
from ..scenes.kitting import (
    BLOCK_HALF,
    CYLINDER_RADIUS,
    KIT_TRAY_INNER_HALF,
    KIT_TRAY_WALL_HEIGHT,
    PIECE_HALF_HEIGHT,
    PIECES,
    TRAY,
)

# m, how far a piece reaches from its centre in the horizontal plane (at any heading).
FOOTPRINT = {
    "cube": mdl.CUBE_HALF * np.sqrt(2),
    "cylinder": CYLINDER_RADIUS,
    "block": BLOCK_HALF[0] * np.sqrt(2),
}
TRAY_MARGIN = 0.006  # m between the carried piece and the tray walls


def _clears_tray(plan: Plan, transport: Move, piece: str, tray: Pose) -> bool:
    """True when the held piece goes below the tray's wall tops only inside the tray."""
    rim = tray.position[2] + KIT_TRAY_WALL_HEIGHT + TRAY_MARGIN
    return rec.held_inside(
        plan.end_position(),
        transport,
        tray,
        rim,
        PIECE_HALF_HEIGHT[piece],
        FOOTPRINT[piece] + TRAY_MARGIN,
        KIT_TRAY_INNER_HALF,
    )


def _planner(piece: str):
    def plan_kit(robot: SimRobot, rng: np.random.Generator) -> Plan:
        plan = rec.start_plan(robot)
        where, tray = robot.object_pose(piece), robot.object_pose(TRAY)
        t = rng.uniform(0.8, 1.8)  # idle before the first motion (stretched at the end)

        # Reach: over the piece and down to its centre from above, the fingers turning square to
        # two of its faces.
        top = where.position[2] + PIECE_HALF_HEIGHT[piece]
        reach, _ = rec.reach_square(plan, t, rng, where, top, turn_sd=0.03, turn_each_try=True)
        t = reach.end

        # Grasp: rest, close, rest while the fingers settle.
        t = rec.grasp_in_pause(plan, t, rng)

        # Transport: lift, carry over the tray and lower until the piece nearly touches the floor,
        # near the tray's centre, keeping the grasp's heading.
        here = plan.end_position()
        gap = rng.uniform(0.0005, 0.003)
        spot = tray.compose(Pose.of([*rng.normal(0, 0.01, 2), PIECE_HALF_HEIGHT[piece] + gap]))
        place = spot.position - here
        transport = rec.lift_and_carry(
            plan,
            t,
            rng,
            place,
            lambda move: _clears_tray(plan, move, piece, tray),
            turn=0.0,
            turn_sd=0.03,
        )
        t = transport.end

        # Release, retreat, idle.
        return rec.release_and_leave(plan, t, rng)

    return plan_kit


for _piece in PIECES:
    rec.register_demonstrator(f"kit_{_piece}", _planner(_piece))
