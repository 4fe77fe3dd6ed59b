"""The erasing demonstrator: a person guides the arm to grasp the duster and wipe the board's strip.

Script, every part varied by the seed: reach the duster's knob from above, the fingers square to two
of its faces; rest, close, rest; carry it onto the board in one motion (lift, carry, lower straight
down), turning its long side across the strip, and set it down at the strip's start pressed
PRESS_DEPTH onto the board; rest there (this rest is the boundary where the duster is near its goal
but not on it); wipe along the strip in one push away from the robot, keeping the duster pressed;
rest, open, rest; retreat up. Motions are single bells of speed (``cobt.sim.recorder.Move``), unequal
from one to the next; the whole lasts 17–25 s.
"""

from __future__ import annotations

import numpy as np

from ...geometry import Pose, quat_to_matrix
from .. import recorder as rec
from ..recorder import Move, Plan, nearest_equivalent, paced, yaw_of
from ..robot import SimRobot
from ..scenes.erasing import (
    BOARD_HALF,
    FELT_HALF,
    GRASP_ABOVE_BLOCK,
    GRASP_HEIGHT,
    KNOB_HALF,
    PRESS_DEPTH,
    STRIP_X,
)

DURATION_RANGE = (17.0, 25.0)  # s, a demonstration's length is drawn from this range
# Where the felt's centre starts and ends the wipe, along the board's x (m, board frame): the felt's
# 5 cm footprint then overhangs both ends of the strip by at least 5 mm.
WIPE_START_X = (STRIP_X[0] + FELT_HALF[0] - 0.015, STRIP_X[0] + FELT_HALF[0] - 0.005)
WIPE_END_X = (STRIP_X[1] - FELT_HALF[0] + 0.005, STRIP_X[1] - FELT_HALF[0] + 0.015)
WIPE_PEAK_SPEED = (0.08, 0.2)  # m/s
GRASP_ABOVE_FRAME = (0.0, 0.003)  # m, the TCP above the knob's grasp point when the hand closes
BOARD_CLEARANCE = 0.012  # m between the carried felt and the board's top until over the board
KNOB_TOP = 2 * KNOB_HALF[2] - GRASP_ABOVE_BLOCK  # m, the knob's top above the duster's frame


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _clears_board(start: np.ndarray, transport: Move, held: np.ndarray, board: Pose) -> bool:
    """True when the carried felt goes below the board's top (plus clearance) only with the whole
    footprint over the board. ``held``: the duster's frame from the TCP, base frame (m)."""
    t = np.linspace(transport.start, transport.end, 300)
    frame = start + transport.displacement(t) + held
    low = frame[:, 2] - GRASP_HEIGHT < board.position[2] + BOARD_CLEARANCE
    local = (frame[low] - board.position) @ quat_to_matrix(board.quaternion)
    # The turn is done by then: the felt's sides lie along the board's.
    return bool(
        np.all(
            (np.abs(local[:, 0]) <= BOARD_HALF[0] - FELT_HALF[0])
            & (np.abs(local[:, 1]) <= BOARD_HALF[1] - FELT_HALF[1])
        )
    )


def plan(robot: SimRobot, rng: np.random.Generator) -> Plan:
    """The expert's script (there is no novice erasing)."""
    plan = rec.start_plan(robot)
    duster, board = robot.object_pose("duster"), robot.object_pose("board")
    board_rot = quat_to_matrix(board.quaternion)

    t = rng.uniform(0.8, 1.8)  # idle before the first motion (stretched at the end)

    # Reach: over the knob and down to it, arriving from above, the fingers turning square to two
    # of its faces.
    duster_yaw = yaw_of(duster.quaternion)
    grasp_yaw = nearest_equivalent(duster_yaw, plan.start_yaw, np.pi / 2) + rng.normal(0, 0.03)
    offset = np.array([*rng.normal(0, 0.001, 2), rng.uniform(*GRASP_ABOVE_FRAME)])
    grasp = duster.position + offset - plan.start
    reach = rec.reach_from_above(
        plan,
        t,
        rng,
        grasp,
        duster.position[2] + KNOB_TOP,
        duster.position,
        turn=grasp_yaw - plan.start_yaw,
        skew_once=True,
    )
    t = reach.end

    # Grasp: rest, close, rest while the fingers settle on the knob.
    t = rec.grasp_in_pause(plan, t, rng)

    # Transport: lift, carry over the strip's start and lower the duster onto the board in one
    # motion, turning its long side across the strip (the duster's x along the board's x).
    here = plan.end_position()
    board_yaw = yaw_of(board.quaternion)
    turn = nearest_equivalent(board_yaw, duster_yaw, np.pi) - duster_yaw + rng.normal(0, 0.02)
    held = _rot_z(turn) @ (duster.position - (plan.start + grasp))  # duster frame from the TCP
    start_x = rng.uniform(*WIPE_START_X)
    lateral_y = rng.normal(0, 0.003)
    on_board = board.position + board_rot @ [start_x, lateral_y, 0.0]
    set_down = on_board + [0, 0, GRASP_HEIGHT - PRESS_DEPTH - rng.uniform(0, 0.001)] - held - here
    transport = rec.lift_and_carry(
        plan,
        t,
        rng,
        set_down,
        lambda move: _clears_board(here, move, held, board),
        turn=turn,
        skew_once=True,
        lower_sd=0.005,
    )
    t = transport.end

    # Rest on the strip's start, pressing.
    t += rng.uniform(0.5, 0.9)

    # Wipe: one push along the strip, at the pressed height, with a slight sideways bow.
    end_x = rng.uniform(*WIPE_END_X)
    along = board_rot @ [end_x - start_x, rng.normal(0, 0.002), 0.0]
    bow = board_rot @ [0.0, rng.normal(0, 0.004), 0.0]
    controls = [np.zeros(3), along / 3 + bow, 2 * along / 3 + bow, along]
    wipe = paced(
        t, controls, rng.uniform(*WIPE_PEAK_SPEED), rng.normal(0, 0.01), rng.uniform(0.9, 1.1)
    )
    plan.moves.append(wipe)
    t = wipe.end

    # Release, retreat, idle.
    return rec.release_and_leave(plan, t, rng, pause=(0.3, 0.6), duration_range=DURATION_RANGE)


rec.register_demonstrator("erasing", plan)
