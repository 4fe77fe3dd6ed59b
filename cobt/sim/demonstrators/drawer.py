"""The drawer demonstrator: a person guides the arm to grasp the drawer's handle and pull it open.

Script, every part varied by the seed: reach the handle bar from above, the fingers turning to
close across the bar (along the cabinet's x); rest, close, rest; pull the drawer out by
``DEMO_TRAVEL`` along its slide in one smooth motion (a single bell of speed, straight along the
rail: the hand follows the slide's direction); rest, open, rest; retreat straight up, drifting a
little. Motions are ``cobt.sim.recorder.Move``; the whole lasts 17–24 s.

A novice (``mistakes``, from ``cobt.sim.recorder.NOVICE_MISTAKES``) makes the pilot study's mistakes on
the handle as on the cube: closes, opens and closes again in the grasp pause with a nudge between
(re-grasp); closes while still arriving at the bar and pulls without a pause (merged grasp); opens
while the pull is still ending and rises without a pause (merged release); lets go of the robot
barely clear of the handle (sloppy retreat).
"""

from __future__ import annotations

import numpy as np

from .. import recorder as rec
from ..recorder import Move, Plan, duration_for, lift_controls, nearest_equivalent, paced, yaw_of
from ..robot import SimRobot
from ..scenes.drawer import DEMO_TRAVEL, HANDLE_HALF

# m, RMS error of the grasp point across the bar (the fingers centre it as they close) and along it.
GRASP_ACROSS, GRASP_ALONG = 0.001, 0.006
GRASP_HEIGHT = (-0.001, 0.002)  # m, TCP above the bar's centre: every pad bump bears on the bar
PULL_PEAK_SPEED = (0.12, 0.28)  # m/s
# m, RMS of the hand's sideways and vertical wander from the rail's line over the pull.
PULL_WANDER = 0.0015


def _drawer_plan(
    robot: SimRobot, rng: np.random.Generator, mistakes: frozenset[str], mrng: np.random.Generator
) -> Plan:
    """The expert's script, with ``mistakes`` (from NOVICE_MISTAKES) drawn from ``mrng``."""
    plan = rec.start_plan(robot)
    handle = robot.object_pose("drawer").position
    cabinet_yaw = yaw_of(robot.object_pose("cabinet").quaternion)
    inward = np.array([np.cos(cabinet_yaw), np.sin(cabinet_yaw), 0.0])  # the cabinet's x
    along = np.array([-inward[1], inward[0], 0.0])  # the bar's axis

    t = rng.uniform(0.8, 1.8)  # idle before the first motion (stretched at the end)

    # Reach: over the bar and down onto it, the fingers turning to close along the cabinet's x.
    grasp_yaw = nearest_equivalent(cabinet_yaw + np.pi / 2, plan.start_yaw, np.pi)
    offset = (
        rng.normal(0, GRASP_ACROSS) * inward
        + rng.normal(0, GRASP_ALONG) * along
        + [0, 0, rng.uniform(*GRASP_HEIGHT)]
    )
    grasp = handle + offset - plan.start
    reach = rec.reach_from_above(
        plan,
        t,
        rng,
        grasp,
        handle[2] + HANDLE_HALF[2],
        plan.end_position() + grasp,
        turn=grasp_yaw - plan.start_yaw,
        turn_sd=0.02,
    )
    t = reach.end

    # Grasp: rest, close, rest while the fingers settle on the bar; a novice may close while the
    # arm still arrives, or re-grasp after a nudge of a few millimetres along the bar.
    t = rec.grasp_in_pause(
        plan,
        t,
        rng,
        settle=(0.3, 0.6),
        mistakes=mistakes,
        mistake_rng=mrng,
        nudge=lambda r: r.normal(0, 0.004) * along,
    )

    # Pull: out along the slide (the cabinet's −x), one bell of speed; the hand wanders a little
    # off the rail's line, which the grasp absorbs.
    travel = rng.uniform(*DEMO_TRAVEL)
    wander = np.array([0.0, *rng.normal(0, PULL_WANDER, 2)])
    frame = np.column_stack([-inward, along, [0, 0, 1]])  # pull direction, sideways, up
    controls = [
        frame @ (np.array([s * travel, 0, 0]) + w * wander)
        for s, w in ((0, 0), (1 / 3, 1), (2 / 3, 1), (1, 0))
    ]
    pull = Move(t, 1.0, controls)
    pull = Move(
        t,
        duration_for(pull.length, rng.uniform(*PULL_PEAK_SPEED)),
        controls,
        rng.normal(0, 0.01),
        rng.uniform(0.9, 1.1),
    )
    plan.moves.append(pull)
    t = pull.end

    # Release: rest, open, rest.
    t = rec.gripper_in_pause(plan, t, rng, 0.0)

    # Retreat: straight up out of the handle first, then up to 13–17 cm, drifting a little.
    up = np.array([*rng.normal(0, 0.015, 2), rng.uniform(0.13, 0.17)])
    retreat_peak = rng.uniform(0.15, 0.3)
    if "sloppy_retreat" in mistakes:
        # Lets go of the robot barely clear of the handle.
        up = np.array([*mrng.normal(0, 0.003, 2), mrng.uniform(0.035, 0.045)])
        retreat_peak = mrng.uniform(0.05, 0.1)
    if "merged_release" in mistakes:
        # Opens while the pull still ends and rises without a pause: pull, release and retreat
        # become one motion.
        release = pull.start + mrng.uniform(0.85, 0.92) * pull.duration
        plan.gripper[-1] = (release, 0.0)
        t = release + mrng.uniform(0.1, 0.2)
    retreat = paced(t, lift_controls(up), retreat_peak)
    plan.moves.append(retreat)
    t = plan.motion_end

    return rec.finish(plan, t, rng)


rec.register_novice_demonstrator("drawer", _drawer_plan)
