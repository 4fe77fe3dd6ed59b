"""The pick-and-place demonstrator: reach the cube from above, grasp it in a pause, carry it over
the tray and lower it, release in a pause, retreat. The novice mode makes every mistake of
``NOVICE_MISTAKES`` (re-grasp, merged grasp, merged release, sloppy retreat).
"""

from __future__ import annotations

import numpy as np

from ...geometry import Pose, quat_multiply, quat_to_matrix
from .. import model as mdl
from .. import recorder as rec
from ..recorder import DOWN, Move, Plan, lift_controls, paced
from ..robot import SimRobot

TRAY_MARGIN = 0.006  # m between the carried cube's corners and the tray walls


def _pick_place_plan(
    robot: SimRobot, rng: np.random.Generator, mistakes: frozenset[str], mrng: np.random.Generator
) -> Plan:
    """The expert's script, with ``mistakes`` (from NOVICE_MISTAKES) drawn from ``mrng``."""
    plan = rec.start_plan(robot)
    cube, tray = robot.object_pose("cube"), robot.object_pose("tray")

    t = rng.uniform(0.8, 1.8)  # idle before the first motion (stretched at the end)

    # Reach: one motion over the cube and down to grasp height, arriving from above, the fingers
    # turning square to two of the cube's faces.
    reach, _ = rec.reach_square(
        plan, t, rng, cube, cube.position[2] + mdl.CUBE_HALF, turn_sd=0.03, turn_each_try=True
    )
    t = reach.end

    # Grasp: rest, close, rest while the fingers settle on the cube; a novice may close while the
    # arm still arrives, or re-grasp after a nudge of a few millimetres.
    t = rec.grasp_in_pause(
        plan,
        t,
        rng,
        mistakes=mistakes,
        mistake_rng=mrng,
        nudge=lambda r: np.array([*r.normal(0, 0.004, 2), 0.0]),
    )

    # Transport: lift, carry over the tray and lower to place height in one motion, keeping the
    # grasp's heading (open fingers clear the tray's walls at any heading).
    here = plan.end_position()
    # Lowered until the cube (nearly) touches the tray floor, so that it does not drop when released.
    gap = rng.uniform(0.0005, 0.003)
    place = tray.position + [*rng.normal(0, 0.006, 2), mdl.CUBE_HALF + gap] - here
    transport = rec.lift_and_carry(
        plan, t, rng, place, lambda move: _clears_tray(plan, move, tray), turn=0.0, turn_sd=0.03
    )
    t = transport.end

    # Release: rest, open, rest.
    t = rec.gripper_in_pause(plan, t, rng, 0.0)

    # Retreat: up about 15 cm, drifting back a little.
    up = np.array([-abs(rng.normal(0, 0.02)), rng.normal(0, 0.02), rng.uniform(0.13, 0.17)])
    retreat_peak = rng.uniform(0.15, 0.3)
    side = np.zeros(3)
    if "sloppy_retreat" in mistakes:
        # Drags the open fingers sideways, across the fingers' closing axis, so that a pad pushes
        # the cube a few millimetres, then lets go of the robot barely clear of the cube.
        up = np.array(
            [-abs(mrng.normal(0, 0.005)), mrng.normal(0, 0.005), mrng.uniform(0.035, 0.045)]
        )
        retreat_peak = mrng.uniform(0.05, 0.1)
        closing_axis = quat_to_matrix(_yaw_quaternion(plan.end_yaw()))[:, 1]
        reach_in = mdl.GRIPPER_STROKE / 2 - mdl.CUBE_HALF + mrng.uniform(0.002, 0.008)
        side = mrng.choice([-1.0, 1.0]) * reach_in * closing_axis
    if "merged_release" in mistakes:
        # Opens while still lowering the cube and rises without a pause: transport, release and
        # retreat become one motion.
        release = transport.start + mrng.uniform(0.85, 0.92) * transport.duration
        plan.gripper[-1] = (release, 0.0)
        t = release + mrng.uniform(0.1, 0.2)
    controls = lift_controls(up)
    if side.any():
        # One motion: sideways at grasp height first, rising only once the pad has pushed.
        controls = [np.zeros(3), 1.3 * side, side + [0, 0, 0.3 * up[2]], side + up]
    retreat = paced(t, controls, retreat_peak)
    plan.moves.append(retreat)
    t = plan.motion_end

    return rec.finish(plan, t, rng)


def _yaw_quaternion(yaw: float) -> np.ndarray:
    """The TCP pointing down, turned ``yaw`` rad about the base z axis (wxyz)."""
    return quat_multiply(np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]), DOWN)


def _clears_tray(plan: Plan, transport: Move, tray: Pose) -> bool:
    """True when the held cube goes below the tray's wall tops only inside the tray."""
    # Before the transport is appended, the plan ends where the transport starts.
    rim = tray.position[2] + mdl.TRAY_WALL_HEIGHT + TRAY_MARGIN
    return rec.held_inside(
        plan.end_position(),
        transport,
        tray,
        rim,
        mdl.CUBE_HALF,
        mdl.CUBE_HALF * np.sqrt(2) + TRAY_MARGIN,
        mdl.TRAY_INNER_HALF,
    )


rec.register_novice_demonstrator("pick_place", _pick_place_plan)
