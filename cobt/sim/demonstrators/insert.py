"""The insert demonstrator: a person guides the arm to put the peg (35 mm cube) into the slot's hole.

Script, every part varied by the seed: reach the peg from above, the fingers square to two of its
faces; rest, close, rest; carry it to a point straight above the hole, 8–12 cm up, turning the
fingers along the slot's finger groove; rest there (the hand steadies the peg over the hole: this
rest is the boundary where the peg is near its goal but not yet on it); lower it straight down
into the hole until it touches the hole's floor; rest, open, rest; retreat straight up out of the
groove. Motions are single bells of speed (``cobt.sim.recorder.Move``); the whole lasts 19–27 s.
"""

from __future__ import annotations

import numpy as np

from ...geometry import Pose, quat_to_matrix
from .. import recorder as rec
from ..recorder import Move, Plan, duration_for, nearest_equivalent, paced, yaw_of
from ..robot import SimRobot
from ..scenes.insert import PEG_HALF, SLOT_DEPTH, SLOT_HALF

DURATION_RANGE = (19.0, 27.0)  # s, a demonstration's length is drawn from this range
ABOVE_HOLE = (0.08, 0.12)  # m, the peg's centre over its place in the hole after the transport
# m, the grasp point (TCP) above the peg's centre: the pads' bumps then hold the peg's upper part
# and the fingertips stay clear of the hole's floor.
GRASP_ABOVE_CENTRE = (0.001, 0.004)
SLOT_CLEARANCE = 0.015  # m between the carried peg's bottom and the block's top while over it
AIM_ERROR = 0.0005  # m, RMS error with which the hand aligns the peg over the hole


def _finger_x(yaw: float) -> np.ndarray:
    """The TCP's x axis (across the finger pads) in the base frame at ``yaw`` rad."""
    return np.array([np.cos(yaw), np.sin(yaw), 0.0])


def _positions(plan: Plan, move: Move, n: int = 300) -> np.ndarray:
    """(n, 3) m, the TCP's intended path during ``move`` when it is appended to ``plan``."""
    t = np.linspace(move.start, move.end, n)
    return plan.end_position() + move.displacement(t)


def _clears_slot(plan: Plan, transport: Move, slot: Pose, peg_below_tcp: float) -> bool:
    """True when the carried peg's bottom stays SLOT_CLEARANCE above the block wherever it passes
    over (or beside) it."""
    p = _positions(plan, transport)
    local = (p - slot.position) @ quat_to_matrix(slot.quaternion)
    over = np.max(np.abs(local[:, :2]), axis=1) <= SLOT_HALF + PEG_HALF * np.sqrt(2) + 0.01
    bottom = local[over, 2] - peg_below_tcp - PEG_HALF
    return bool(np.all(bottom >= SLOT_DEPTH + SLOT_CLEARANCE))


def plan(robot: SimRobot, rng: np.random.Generator) -> Plan:
    """The expert's insert script (there is no novice insert)."""
    plan = rec.start_plan(robot)
    peg, slot = robot.object_pose("peg"), robot.object_pose("slot")

    t = rng.uniform(0.8, 1.8)  # idle before the first motion (stretched at the end)

    # Reach: over the peg and down to grasp height in one motion, arriving from above, the fingers
    # turning square to two of the peg's faces.
    above_centre = rng.uniform(*GRASP_ABOVE_CENTRE)
    reach, grasp = rec.reach_square(
        plan, t, rng, peg, peg.position[2] + PEG_HALF, above_centre, turn_sd=0.02, skew_once=True
    )
    t = reach.end

    # Grasp: rest, close, rest while the fingers settle on the peg (they centre it between them,
    # along the TCP's y axis; along its x axis the peg stays where the hand put it). The hand
    # holds still while it closes (a tight fit for the continuous style's slow phase): the place
    # aims with the planned grasp, and a hand that drifted 8 mm while the pads closed held the
    # peg up to 6 mm off it, put it 4 mm off the hole's axis (2.5 mm of play) and jammed it
    # tilted in the hole (continuous seeds 2, 7 and 8).
    plan.tight.append(t)
    t = rec.grasp_in_pause(plan, t, rng)
    # m, the peg's centre from the TCP along the TCP's x axis
    in_hand = float((peg.position - plan.start - grasp) @ _finger_x(plan.end_yaw()))

    # Transport: lift, carry and come to rest straight above the hole, the fingers turned along the
    # slot's groove (the slot's y axis) and the peg's centre over the hole's axis.
    here = plan.end_position()
    groove_yaw = nearest_equivalent(yaw_of(slot.quaternion), plan.end_yaw(), np.pi)
    hole = slot.position + [*rng.normal(0, AIM_ERROR, 2), PEG_HALF]
    hole_tcp = hole - in_hand * _finger_x(groove_yaw) + [0, 0, above_centre]  # the TCP, peg in
    over = hole_tcp + [0, 0, rng.uniform(*ABOVE_HOLE)]
    transport = rec.lift_and_carry(
        plan,
        t,
        rng,
        over - here,
        lambda move: _clears_slot(plan, move, slot, above_centre),
        turn=groove_yaw - plan.end_yaw(),
        turn_sd=0.01,
        skew_once=True,
        heights=(0.03, 0.06),
    )
    t = transport.end

    # Rest over the hole, steadying the peg.
    t += rng.uniform(0.4, 0.8)

    # Place: straight down the hole, slowing as it goes in, until the peg touches its floor. Then
    # the peg neither drops nor shifts when released, so the release's transform (the TCP in the
    # peg's frame after it) is the grasp's: a release that ended higher above the peg would, at run
    # time, chase a goal on the held peg upwards and pull it out of the hole before opening.
    gap = rng.uniform(-0.0005, 0.001)
    down = hole_tcp + [0, 0, gap] - over
    controls = [np.zeros(3), down * 0.3, down * 0.75, down]
    place = Move(
        t,
        duration_for(float(np.linalg.norm(down)), rng.uniform(0.18, 0.28)),
        controls,
        0.0,
        rng.uniform(0.8, 0.9),
    )
    plan.moves.append(place)
    t = place.end

    # Release: rest, open, rest; the peg sits in the hole (a tight fit).
    plan.tight.append(t)
    t = rec.gripper_in_pause(plan, t, rng, 0.0)

    # Retreat: straight up out of the groove, drifting back a little once clear of the block.
    up = np.array([-abs(rng.normal(0, 0.01)), rng.normal(0, 0.01), rng.uniform(0.13, 0.17)])
    controls = [np.zeros(3), [0, 0, 0.45 * up[2]], [*up[:2], 0.75 * up[2]], up]
    retreat = paced(t, controls, rng.uniform(0.15, 0.3))
    plan.moves.append(retreat)
    t = plan.motion_end

    return rec.finish(plan, t, rng, DURATION_RANGE)


rec.register_demonstrator("insert", plan)
