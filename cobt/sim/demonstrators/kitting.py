"""The kitting demonstrations: one pick-and-place per piece (tasks ``kit_cube``, ``kit_cylinder``,
``kit_block``), each carrying its piece into the kit tray near the tray's centre.

The script is the pick-and-place expert's (cobt.sim.recorder): reach over the piece and down to its
centre from above, rest while the gripper closes, lift-carry-lower in one motion to just above the
tray floor, rest while it opens, retreat upwards; speeds, pauses, paths and the whole length drawn
from the seed. Novice mistakes are not modelled here (``mistakes`` is ignored).
"""

from __future__ import annotations

import numpy as np

from ...geometry import Pose, quat_to_matrix
from .. import model as mdl
from ..recorder import (
    FINGERTIP_BELOW_TCP,
    Move,
    Plan,
    duration_for,
    nearest_equivalent,
    paced,
    register_demonstrator,
    release_and_leave,
    yaw_of,
)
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
FOOTPRINT = {"cube": mdl.CUBE_HALF * np.sqrt(2), "cylinder": CYLINDER_RADIUS,
             "block": BLOCK_HALF[0] * np.sqrt(2)}
STRADDLE_TOLERANCE = 0.01  # m: TCP this close (xy) to the piece before the fingertips pass its top
TRAY_MARGIN = 0.006  # m between the carried piece and the tray walls






def _straddles(plan: Plan, reach: Move, piece: str, where: np.ndarray) -> bool:
    """True when the open fingertips pass below the piece's top only with the TCP over it."""
    t = np.linspace(reach.start, reach.end, 300)
    p = plan.end_position() + reach.displacement(t)
    low = p[:, 2] - FINGERTIP_BELOW_TCP < where[2] + PIECE_HALF_HEIGHT[piece] + 0.01
    off = np.linalg.norm(p[:, :2] - where[:2], axis=1)
    return bool(np.all(off[low] <= STRADDLE_TOLERANCE))


def _clears_tray(plan: Plan, transport: Move, piece: str, tray: Pose) -> bool:
    """True when the held piece goes below the tray's wall tops only inside the tray."""
    t = np.linspace(transport.start, transport.end, 300)
    p = plan.end_position() + transport.displacement(t)
    rim = tray.position[2] + KIT_TRAY_WALL_HEIGHT + TRAY_MARGIN
    low = p[:, 2] - PIECE_HALF_HEIGHT[piece] < rim
    local = (p[low] - tray.position) @ quat_to_matrix(tray.quaternion)
    reach = FOOTPRINT[piece] + TRAY_MARGIN
    hx, hy = KIT_TRAY_INNER_HALF
    return bool(np.all((np.abs(local[:, 0]) <= hx - reach) & (np.abs(local[:, 1]) <= hy - reach)))


def _planner(piece: str):
    def plan_kit(robot: SimRobot, rng: np.random.Generator, mistakes=frozenset(),
                 mistake_rng=None) -> Plan:
        plan = Plan(start=robot.ee_pose().position.copy(), start_yaw=0.0)
        where, tray = robot.object_pose(piece), robot.object_pose(TRAY)
        t = rng.uniform(0.8, 1.8)  # idle before the first motion (stretched at the end)

        # Reach: over the piece and down to its centre from above, the fingers turning square to
        # two of its faces.
        grasp_yaw = nearest_equivalent(yaw_of(where.quaternion), plan.start_yaw, np.pi / 2)
        grasp = where.position + [*rng.normal(0, 0.001, 2), rng.uniform(0.0, 0.004)] - plan.start
        lateral = np.array([*rng.normal(0, 0.03, 2), rng.uniform(-0.02, 0.03)])
        peak = rng.uniform(0.25, 0.45)
        for approach in np.arange(rng.uniform(0.07, 0.12), 0.3, 0.02):
            controls = [np.zeros(3), 0.4 * grasp + lateral, grasp + [0, 0, approach], grasp]
            reach = Move(t, 1.0, controls, grasp_yaw + rng.normal(0, 0.03) - plan.start_yaw)
            reach = Move(t, duration_for(reach.length, peak), controls, reach.turn,
                         rng.uniform(0.9, 1.1))
            if _straddles(plan, reach, piece, where.position):
                break
        plan.moves.append(reach)
        t = reach.end

        # Grasp: rest, close, rest while the fingers settle.
        t += rng.uniform(0.25, 0.5)
        plan.gripper.append((t, 1.0))
        t += 0.45 + rng.uniform(0.25, 0.5)

        # Transport: lift, carry over the tray and lower until the piece nearly touches the floor,
        # near the tray's centre, keeping the grasp's heading.
        here = plan.end_position()
        gap = rng.uniform(0.0005, 0.003)
        spot = tray.compose(Pose.of([*rng.normal(0, 0.01, 2), PIECE_HALF_HEIGHT[piece] + gap]))
        place = spot.position - here
        lift = np.array([*rng.normal(0, 0.015, 2), rng.uniform(0.10, 0.16)])
        peak = rng.uniform(0.3, 0.5)
        turn = rng.normal(0, 0.03)
        for above in np.arange(rng.uniform(0.07, 0.12), 0.3, 0.02):
            lower = np.array([*rng.normal(0, 0.01, 2), above])
            controls = [np.zeros(3), lift, place + lower, place]
            transport = paced(t, controls, peak, turn, rng.uniform(0.9, 1.1))
            if _clears_tray(plan, transport, piece, tray):
                break
        plan.moves.append(transport)
        t = transport.end

        # Release, retreat, idle.
        return release_and_leave(plan, t, rng)

    return plan_kit


for _piece in PIECES:
    register_demonstrator(f"kit_{_piece}", _planner(_piece))
