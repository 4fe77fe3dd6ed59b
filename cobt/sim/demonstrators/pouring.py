"""The scripted demonstration of pouring (``cobt record pouring``).

The hand reaches the cup from above, its fingers closing square to two of its faces, rests while
the gripper closes, carries the cup over the bowl and rests there, near its +x wall: the
demonstration's extra ``o=near`` boundary, the cup well on its way but not yet where it is finally
set down. Then one continuous pour: it tilts the cup 100–105° about the grasp axis so that its
mouth faces along the pouring direction, holds while the balls fall, tilts it back while moving it
over the bowl's +x wall, and sets it down on the table beside that wall. It rests while the
gripper opens and retreats upwards. Everything is varied by the seed.

The cup is set down on the bowl's +x side (away from the robot) rather than on the side it came
from: the tree's ``o=near`` must hold after the transport from any trial's start, so the set-down
spot has to lie away from where trials place the cup, and the rest before the pour as close to it
as the pour allows. The pouring direction is the one of the four the square grasp allows (normal
to the cup's faces) that is within 45° of the bowl's y axis and leans away from the +x wall
(:func:`pouring_direction`): across the reach of the arm (tipping towards ±x swings the wrist 14 cm
in or out, beyond the arm's reach at the workspace's near or far edge), and never throwing the
balls towards the wall the rest is close to.
"""

from __future__ import annotations

import numpy as np

from ...geometry import Pose, quat_from_yaw, quat_multiply, quat_to_matrix
from .. import model as mdl
from .. import recorder as rec
from ..recorder import DURATION_RANGE, Move, Plan, duration_for, yaw_of
from ..robot import SimRobot
from ..scenes import pouring as scene

# The demonstration lasts longer than a pick-and-place: the pour adds ~8 s.
POUR_DURATION_RANGE = (DURATION_RANGE[0] + 6.0, DURATION_RANGE[1] + 4.0)  # s
POUR_TILT = (np.radians(100.0), np.radians(105.0))  # rad, how far the cup is tipped
# rad/s, mean rates of tipping the cup and of tipping it back (the peak is 1.875 times this).
# Tipping is slow: the tool axis passes near the arm's wrist singularity when it goes horizontal
# across the arm (pouring along y), where a faster tilt lags by centimetres and flings the balls.
TIP_RATE = 0.5
BACK_RATE = 0.6
# Where the hand rests before pouring: the held cup's bottom NEAR_CLEARANCE above the bowl's wall
# tops, the TCP NEAR_BACK from the bowl centre against the pour direction (the balls land 2–3 cm
# further on, ahead of it, still well inside the bowl) and NEAR_OUT towards the +x wall. The rest is
# as close as that to where the cup is set down: the tree's ``o=near`` holds only once the cup is
# 5 cm closer to its set-down spot than it started, and trials may start the cup just 15 cm from
# there (the rest lies 9–11 cm from it).
NEAR_CLEARANCE = (0.008, 0.012)  # m
NEAR_BACK = (0.02, 0.03)  # m
NEAR_OUT = (0.028, 0.036)  # m
SET_DOWN_GAP = (0.008, 0.012)  # m between the set-down cup and the bowl's outer wall
DRIFT = (0.003, 0.012)  # m the hand drifts towards the +x wall while it tips the cup
SET_DOWN_CLEARANCE = (
    0.025  # m the cup's bottom keeps above the wall tops until it is beside the wall
)
CLEARANCE = 0.006  # m the carried cup keeps above the bowl's wall tops when over or beside them
# m the hand itself (palm, wrist coupling, fingers) keeps above the bowl's wall tops wherever it is
# over them, and above its floor inside it. The cup's mouth is on the hand's side of the grasp, so
# tipping it swings the wrist forwards and down over the bowl: a hand held only as high as the cup
# needs knocked the bowl up to 3 cm aside in every seed tried (the pour then ended relative to a
# bowl that had moved). Tipped 125°, the coupling 13 cm above the TCP comes 11 cm below it over
# the far wall, and the TCP had to pour from 15 cm above the floor, throwing balls over the walls;
# tipped at most 105° (POUR_TILT), 6 cm would do and the cup's own clearance decides.
HAND_CLEARANCE = 0.01
OUTER_HALF = scene.BOWL_INNER_HALF + scene.BOWL_WALL  # m


def _cup_extent(relative_yaw: float) -> float:
    """m, half the extent of the cup's square footprint along an axis ``relative_yaw`` rad from
    its faces."""
    return scene.CUP_HALF * (abs(np.cos(relative_yaw)) + abs(np.sin(relative_yaw)))


def _cup_clears_bowl(
    points: np.ndarray,
    bowl: Pose,
    relative_yaw: float,
    margin: float = CLEARANCE,
    inside: bool = False,
) -> bool:
    """True when a cup held at TCP ``points`` (n, 3), turned ``relative_yaw`` rad from the bowl,
    comes below the bowl's wall tops (plus ``margin``) only with its footprint outside the bowl
    (or, with ``inside``, wholly over its inner floor as well: the cup leaving the bowl from
    where it poured)."""
    rim = bowl.position[2] + scene.BOWL_WALL_HEIGHT + margin
    low = points[:, 2] - scene.GRASP_HEIGHT < rim
    local = (points[low] - scene.bowl_centre(bowl)) @ quat_to_matrix(bowl.quaternion)
    reach, extent = np.abs(local[:, :2]).max(axis=1), _cup_extent(relative_yaw)
    clear = reach >= OUTER_HALF + extent
    if inside:
        clear |= reach <= scene.BOWL_INNER_HALF - extent
    return bool(np.all(clear))


def _hand_over_bowl(
    hand: np.ndarray, positions: np.ndarray, quaternions: np.ndarray, bowl: Pose
) -> float:
    """m, how far the hand's points (``hand`` (k, 3), TCP frame) at TCP ``positions`` (n, 3) and
    orientations ``quaternions`` (n, 4) stay clear of the bowl at the least: above its wall tops
    wherever they are over a wall (HAND_CLEARANCE either side of it included), above its floor
    wherever they are inside it; +inf when the hand is never over the bowl."""
    rim = bowl.position[2] + scene.BOWL_WALL_HEIGHT
    rot = quat_to_matrix(bowl.quaternion)
    lowest = np.inf
    for p, q in zip(positions, quaternions, strict=True):
        world = p + hand @ quat_to_matrix(q).T
        reach = np.abs(((world - scene.bowl_centre(bowl)) @ rot)[:, :2]).max(axis=1)
        wall = (reach >= scene.BOWL_INNER_HALF - HAND_CLEARANCE) & (
            reach <= OUTER_HALF + HAND_CLEARANCE
        )
        inside = reach < scene.BOWL_INNER_HALF - HAND_CLEARANCE
        if wall.any():
            lowest = min(lowest, float(world[wall, 2].min()) - rim)
        if inside.any():
            lowest = min(lowest, float(world[inside, 2].min()) - bowl.position[2])
    return lowest


def _tipping_height(
    hand: np.ndarray, at: np.ndarray, yaw: float, tilt_axis: np.ndarray, bowl: Pose
) -> float:
    """m, the least TCP height at which the hand tipping at ``at`` (x, y used) through the
    largest POUR_TILT about ``tilt_axis``, drifting the most towards the +x wall on the way, and
    tipping back from there, keeps HAND_CLEARANCE clear of the bowl (:func:`_hand_over_bowl`)."""
    fractions = np.linspace(0.0, 1.0, 25)
    bowl_x = quat_to_matrix(bowl.quaternion)[:, 0]
    # tipping: the drift grows with the tilt; tipping back: the whole drift, the tilt shrinking
    drifts = np.concatenate([fractions, np.ones_like(fractions)])
    positions = np.array([[*at[:2], 0.0]]) + np.outer(drifts, DRIFT[1] * bowl_x)
    down = quat_multiply(quat_from_yaw(yaw), rec.DOWN)
    turns = np.outer(np.tile(fractions, 2) * POUR_TILT[1], tilt_axis)
    quaternions = quat_multiply(
        rec.rotation_from_vector(turns), np.broadcast_to(down, (len(turns), 4))
    )
    # With the TCP at height 0 the hand clears the bowl by ``lowest``: raise it by what is missing.
    lowest = _hand_over_bowl(hand, positions, quaternions, bowl)
    return HAND_CLEARANCE - lowest


def pouring_direction(cup_yaw: float, bowl_x: np.ndarray) -> np.ndarray:
    """(3,) the horizontal unit vector the mouth of a cup at yaw ``cup_yaw`` (rad) faces when it
    is tipped, for a bowl whose x axis is ``bowl_x`` (3,): of the four the square grasp allows
    (normal to the cup's faces), the two nearest the bowl's y axis, and of those the one leaning
    away from the +x wall (either when both lie along y)."""
    faces = cup_yaw + np.arange(4) * np.pi / 2
    normals = np.stack([np.cos(faces), np.sin(faces), np.zeros(4)], axis=1)
    bowl_y = np.cross([0.0, 0.0, 1.0], bowl_x)
    across = np.argsort(-np.abs(normals @ bowl_y), kind="stable")[:2]
    return normals[min(across, key=lambda k: float(normals[k] @ bowl_x))]


def _path(plan: Plan, move: Move) -> np.ndarray:
    t = np.linspace(move.start, move.end, 300)
    return plan.end_position() + move.displacement(t)


def pouring_plan(robot: SimRobot, rng: np.random.Generator) -> Plan:
    """The expert's script (there is no novice pouring)."""
    plan = rec.start_plan(robot)
    cup, bowl = robot.object_pose("cup"), robot.object_pose("bowl")
    bowl_x = quat_to_matrix(bowl.quaternion)[:, 0]
    pour = pouring_direction(yaw_of(cup.quaternion), bowl_x)

    t = rng.uniform(0.8, 1.8)  # idle before the first motion (stretched at the end)

    # Reach: over the cup and down, the fingers turning square to two of its faces and across the
    # pouring direction (fingers close along the TCP y axis, (sin ψ, −cos ψ, 0) at yaw ψ; tipped
    # about it, the mouth faces (−cos ψ, −sin ψ, 0)).
    reach, _ = rec.reach_square(
        plan,
        t,
        rng,
        cup,
        cup.position[2] + scene.CUP_HEIGHT - scene.GRASP_HEIGHT,
        (0.0, 0.003),
        facing=float(np.arctan2(-pour[1], -pour[0])),
        turn_sd=0.03,
    )
    t = reach.end
    yaw = plan.end_yaw()
    tilt_axis = np.array([np.sin(yaw), -np.cos(yaw), 0.0])  # the grasp axis
    pour_direction = np.cross(tilt_axis, [0.0, 0.0, 1.0])  # where the mouth faces when tipped

    # Grasp: rest, close, rest while the fingers settle on the cup.
    t = rec.grasp_in_pause(plan, t, rng)

    # Transport: lift, carry above the bowl near its +x wall and lower a little, in one motion.
    here = plan.end_position()
    cup_in_bowl = yaw_of(cup.quaternion) - yaw_of(bowl.quaternion)  # the cup's yaw, bowl frame
    centre = scene.bowl_centre(bowl)
    near = (
        centre
        - rng.uniform(*NEAR_BACK) * pour_direction
        + rng.uniform(*NEAR_OUT) * bowl_x
        + [*rng.normal(0, 0.003, 2), 0]
    )
    near[2] = (
        mdl.TABLE_TOP_Z
        + scene.BOWL_BASE_THICKNESS
        + scene.BOWL_WALL_HEIGHT
        + scene.GRASP_HEIGHT
        + rng.uniform(*NEAR_CLEARANCE)
    )
    # ... or higher, where the tipping hand would touch the walls.
    hand = rec.hand_outline(robot)
    near[2] = max(near[2], _tipping_height(hand, near, yaw, tilt_axis, bowl))
    near -= here
    transport = rec.lift_and_carry(
        plan,
        t,
        rng,
        near,
        lambda move: _cup_clears_bowl(_path(plan, move), bowl, cup_in_bowl),
        lift_height=(0.11, 0.15),
        turn=0.0,
        turn_sd=0.03,
        turn_each_try=True,
        heights=(0.02, 0.04),
        step=0.01,
        stop=0.2,
    )
    t = transport.end + rng.uniform(0.35, 0.7)  # the rest above the bowl

    # Pour: tip the cup (drifting a little towards the +x wall, where it is going), hold while the
    # balls fall...
    tilt = rng.uniform(*POUR_TILT)
    drift = rng.uniform(*DRIFT) * bowl_x
    tip_time = rng.uniform(1.0, 1.2) * tilt / TIP_RATE
    tip = Move(
        t, tip_time, [np.zeros(3), drift / 3, 2 * drift / 3, drift], tilt=tilt, tilt_axis=tilt_axis
    )
    plan.moves.append(tip)
    t = tip.end + rng.uniform(1.0, 1.5)

    # ... then, without stopping, tip it back (slowly, for the same reason) and, as it comes
    # upright, lift it over the bowl's +x wall and set it down on the table beside that wall: two
    # overlapping motions, one continuous movement whose set-down part has its own bell of speed.
    here = plan.end_position()
    side = OUTER_HALF + _cup_extent(cup_in_bowl) + rng.uniform(*SET_DOWN_GAP)
    down = centre + side * bowl_x + [*rng.normal(0, 0.003, 2), 0]
    down[2] = mdl.TABLE_TOP_Z + scene.GRASP_HEIGHT + rng.uniform(0.0005, 0.003)
    down -= here
    upright = Move(
        t,
        rng.uniform(1.0, 1.2) * tilt / BACK_RATE,
        np.zeros((4, 3)),
        tilt=-tilt,
        tilt_axis=tilt_axis,
    )
    plan.moves.append(upright)
    peak = rng.uniform(0.12, 0.22)
    overlap = rng.uniform(
        0.15, 0.3
    )  # of the set-down, run while the cup turns its last few degrees
    for above in np.arange(rng.uniform(0.06, 0.09), 0.3, 0.01):
        rise = np.array([*(0.3 * down[:2]), rng.uniform(0.015, 0.03)])
        controls = [np.zeros(3), rise, down + [0, 0, above], down]
        duration = duration_for(Move(t, 1.0, controls).length, peak)
        set_down = Move(
            upright.end - overlap * duration,
            duration,
            controls,
            rng.normal(0, 0.02),
            rng.uniform(0.9, 1.1),
        )
        times = np.linspace(upright.start, set_down.end, 400)
        plan.moves.append(set_down)
        # The cup rises out of the bowl from where it poured, partly over the +x wall already,
        # and comes down beside it with a wider margin: the learned motion may cut the corner a
        # little where it turns down. The hand keeps HAND_CLEARANCE from the bowl, or as much
        # as it has where the cup stands beside the wall at the end (a finger then hangs over the
        # wall's top, about 5 mm above it: no lower path than the one that ends there).
        positions, yaws = plan.at(times)
        orientations = plan.orientations(times, yaws)
        top = int(np.argmax(positions[:, 2]))
        at_end = _hand_over_bowl(hand, positions[-1:], orientations[-1:], bowl)
        clears = (
            _cup_clears_bowl(positions[:top], bowl, cup_in_bowl, inside=True)
            and _cup_clears_bowl(positions[top:], bowl, cup_in_bowl, SET_DOWN_CLEARANCE)
            and min(HAND_CLEARANCE, at_end) <= _hand_over_bowl(hand, positions, orientations, bowl)
        )
        if clears:
            break
        plan.moves.pop()
    else:  # nothing lower clears the bowl: the highest tried
        plan.moves.append(set_down)
    t = set_down.end

    # Release, retreat, idle.
    return rec.release_and_leave(plan, t, rng, duration_range=POUR_DURATION_RANGE)


rec.register_demonstrator("pouring", pouring_plan)
