"""The scripted human demonstrator (design §10): it guides the simulated robot by hand and records
what the robot's sensors and an object tracker would, one sample per 2 ms control step.

Each motion of the hand is one smooth curve (a reach arrives at the cube from above; a transport
lifts, carries and lowers) under a minimum-jerk time law, a single bell of speed peaking at
0.15–0.5 m/s, with ~1 mm of smooth tremor on top; the hand rests while the gripper closes or
opens — or, in the continuous style, slows down without stopping (:func:`slowed_down`).
Everything is varied by the seed: layout, speeds, pauses, path shapes and tremor.

Long because it also holds the motion snippets every demonstrator script shares (the reach from
above, the grasp and release pauses, the lift-and-carry search, the straddle and in-tray checks):
one copy here instead of one in each script under ``cobt.sim.demonstrators``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from ..errors import SimulationError
from ..geometry import Pose, quat_multiply, quat_to_matrix
from . import model as mdl
from .robot import SimRobot
from .tasks import get_task, success

DT = 0.002  # s, the control period: one sample per step (500 Hz)
ADVANCE_STEPS = 250  # record() reports its progress every 250 steps (0.5 s simulated)
DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # TCP pointing down, yaw 0 (fingers close along base y)

TREMOR_SPEED = 0.02  # m/s, RMS speed of the hand when "still"
TREMOR_BAND = (1.0, 6.0)  # Hz
TREMOR_TILT = np.radians(0.15)  # rad, RMS wobble of the tool orientation
TRACKER_NOISE = 0.0005  # m, RMS position noise of the object tracker (per sample, white)
TRACKER_TILT = np.radians(0.1)  # rad, RMS orientation noise of the object tracker
DEMO_LAYOUT_JITTER = 0.03  # m, the demonstrator's layout varies by up to this per axis
DEMO_YAW_JITTER = np.radians(15.0)  # rad
DURATION_RANGE = (17.0, 24.0)  # s, a demonstration's length is drawn from this range

# The demonstrator's styles: "paused" rests while the gripper acts and before a careful phase;
# "continuous" never stops between its first and last motion: each pause becomes a slow-down
# (slowed_down), the gripper acting during the slow phase.
STYLES = ("paused", "continuous")
# The slow phase's speed, as a fraction of the slower neighbouring motion's peak (drawn per pause).
SLOW_FRACTION = (0.2, 0.35)
# m, at most: how far the slow phase strays from where the pause was, and where the hand must
# hold still (Plan.tight: a peg in its hole, or a grasp that a precise place aims with)
SLOW_REACH, SLOW_REACH_TIGHT = 0.008, 0.001
SLOW_RAMP = 0.25  # s, the slow phase fades in over the end of one motion and out over the next
SLOW_MAX_HZ = 1.5  # figures of eight per second, at most
TRANSLATING = 0.03  # m/s, a motion's peak speed from which it counts as moving the hand

# The mistakes of the paper's pilot study that a novice makes: re-grasping (the gripper closes,
# opens and closes again in one pause), reaching and grasping in one continuous move (the gripper
# closes while the arm is still arriving, and the lift follows without a pause), a release merged
# into the transport and retreat (the gripper opens while the arm keeps moving), and a sloppy
# retreat that drags the open fingers sideways, nudging the cube, and stays near it.
NOVICE_MISTAKES = ("regrasp", "merged_grasp", "merged_release", "sloppy_retreat")

# Clearances the planner keeps while the hand moves near objects.
FINGERTIP_BELOW_TCP = max(mdl.PAD_HALF[2], mdl.PAD_BUMP_SPREAD[1] + mdl.PAD_BUMP_RADIUS)  # m
STRADDLE_TOLERANCE = 0.01  # m: TCP this close (xy) to the cube before the fingertips pass its top


@dataclass(frozen=True)
class Recording:
    """A recorded demonstration of N samples at 500 Hz, all in the robot base frame.

    ``t`` (N,) s; ``ee`` (N, 7) TCP pose x, y, z (m), qw, qx, qy, qz; ``gripper`` (N,) measured
    closedness 0 open … 1 closed; ``objects`` name → (N, 7) tracked pose, same layout;
    ``placements`` the layout the demonstration started from, name → (x, y, yaw) m, m, rad;
    ``mistakes`` those a novice demonstrator made (empty for the expert); ``joints`` (N, 6) the
    arm's measured joint angles, rad, in the order of ``cobt.sim.model.JOINT_NAMES`` (``ee`` is
    the TCP pose of the previous sample's joint angles: MuJoCo computes site poses before it
    integrates a step); ``style`` the demonstrator's, from STYLES.
    Quaternions are unit and sign-continuous from sample to sample.
    """

    t: np.ndarray
    ee: np.ndarray
    gripper: np.ndarray
    objects: dict[str, np.ndarray]
    task: str
    seed: int
    placements: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    mistakes: tuple[str, ...] = ()
    joints: np.ndarray | None = None
    style: str = "paused"

    @property
    def duration(self) -> float:
        return float(self.t[-1] - self.t[0])


class Move:
    """One motion of the hand: along a cubic Bézier path, with a minimum-jerk time law over its arc
    length (a single bell of speed), turning ``turn`` rad about the base z axis on the way, and
    optionally tilting the tool ``tilt`` rad about a horizontal axis (pouring).

    ``controls`` (4, 3) m are the Bézier points relative to where the motion starts (the first is
    zero); it runs from ``start`` s for ``duration`` s; ``skew`` warps its time (1 = symmetric).
    ``tilt_axis`` (3,) is a horizontal unit vector of the base frame, the tilt turns about it (right
    hand) through the tool centre point under a minimum-jerk law between the fractions
    ``tilt_span`` of the motion's duration.
    """

    def __init__(
        self,
        start: float,
        duration: float,
        controls,
        turn: float = 0.0,
        skew=1.0,
        tilt: float = 0.0,
        tilt_axis=(1.0, 0.0, 0.0),
        tilt_span: tuple[float, float] = (0.0, 1.0),
    ):
        self.start, self.duration, self.turn, self.skew = start, duration, turn, skew
        self.tilt, self.tilt_span = float(tilt), (float(tilt_span[0]), float(tilt_span[1]))
        self.tilt_axis = np.asarray(tilt_axis, float)
        if abs(self.tilt_axis[2]) > 1e-9 or abs(np.linalg.norm(self.tilt_axis) - 1.0) > 1e-9:
            raise SimulationError(f"tilt_axis must be a horizontal unit vector, got {tilt_axis}")
        if not 0.0 <= self.tilt_span[0] < self.tilt_span[1] <= 1.0:
            raise SimulationError(f"tilt_span must be 0 <= begin < end <= 1, got {tilt_span}")
        self.controls = np.asarray(controls, float)
        u = np.linspace(0.0, 1.0, 401)
        arc = np.concatenate(
            [[0.0], np.cumsum(np.linalg.norm(np.diff(self._bezier(u), axis=0), axis=1))]
        )
        self.length = float(arc[-1])
        self._arc, self._u = arc / max(self.length, 1e-12), u

    def _bezier(self, u: np.ndarray) -> np.ndarray:
        c = self.controls
        w = np.stack([(1 - u) ** 3, 3 * u * (1 - u) ** 2, 3 * u**2 * (1 - u), u**3], axis=1)
        return w @ c

    @property
    def end(self) -> float:
        return self.start + self.duration

    def shifted(self, start: float) -> Move:
        return Move(
            start,
            self.duration,
            self.controls,
            self.turn,
            self.skew,
            self.tilt,
            self.tilt_axis,
            self.tilt_span,
        )

    def _progress(self, t: np.ndarray) -> np.ndarray:
        tau = np.clip((t - self.start) / self.duration, 0.0, 1.0) ** self.skew
        return tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)

    def displacement(self, t: np.ndarray) -> np.ndarray:
        """(len(t), 3) m from where the motion starts."""
        return self._bezier(np.interp(self._progress(t), self._arc, self._u))

    def turned(self, t: np.ndarray) -> np.ndarray:
        """(len(t),) rad turned so far; the turn is done by 85 % of the motion."""
        lead = self.start + 0.85 * self.duration
        tau = np.clip((t - self.start) / (lead - self.start), 0.0, 1.0)
        return self.turn * tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)

    def tilted(self, t: np.ndarray) -> np.ndarray:
        """(len(t), 3) rotation vectors (rad, base frame) of the tilt so far."""
        begin, end = (self.start + f * self.duration for f in self.tilt_span)
        tau = np.clip((t - begin) / (end - begin), 0.0, 1.0)
        angle = self.tilt * tau**3 * (10.0 - 15.0 * tau + 6.0 * tau**2)
        return angle[:, None] * self.tilt_axis[None, :]


class SlowPhase(Move):
    """The slow phase that replaces a pause (the continuous style): the hand traces a horizontal
    figure of eight ``loops`` times, ``reach`` m either way along ``across`` and half that along
    ``along`` (horizontal unit vectors), at a steady pace faded in and out over SLOW_RAMP s, and
    ends where it started. Its velocity is never zero inside, and at its start and end points
    along ``across + along``, where it overlaps the motions before and after it."""

    def __init__(self, start: float, duration: float, reach: float, loops: int, across, along):
        super().__init__(start, duration, np.zeros((4, 3)))
        self.reach, self.loops = float(reach), int(loops)
        self.across, self.along = np.asarray(across, float), np.asarray(along, float)
        self.length = FIGURE_OF_EIGHT * self.reach * self.loops

    def shifted(self, start: float) -> Move:
        return SlowPhase(start, self.duration, self.reach, self.loops, self.across, self.along)

    def _progress(self, t: np.ndarray) -> np.ndarray:
        """Fraction of the figure done at ``t``: a steady pace between smoothstep ramps."""
        ramp = min(SLOW_RAMP, self.duration / 2)
        x = np.clip(t - self.start, 0.0, self.duration)

        def ramped(u: np.ndarray) -> np.ndarray:  # ∫ of the ramp 3s² − 2s³ over [0, u], s = u/ramp
            s = np.clip(u / ramp, 0.0, 1.0)
            return ramp * (s**3 - s**4 / 2) + np.maximum(u - ramp, 0.0)

        return (ramped(x) - ramped(x - (self.duration - ramp))) / (self.duration - ramp)

    def displacement(self, t: np.ndarray) -> np.ndarray:
        theta = 2 * np.pi * self.loops * self._progress(t)
        return self.reach * (
            np.sin(theta)[:, None] * self.across[None]
            + 0.5 * np.sin(2 * theta)[:, None] * self.along[None]
        )


_THETA = np.linspace(0.0, 2 * np.pi, 4000, endpoint=False)  # periodic: the mean is exact
FIGURE_OF_EIGHT = 2 * np.pi * float(np.mean(np.hypot(np.cos(_THETA), np.cos(2 * _THETA))))
"""The path length of one figure of eight (sin θ, sin 2θ / 2) per metre of its reach."""


@dataclass
class Plan:
    """What the hand intends: motions from ``start`` (position m, yaw rad), one after the other,
    gripper commands as (time s, value), the whole length ``duration`` s, and ``tight``: times (s)
    in pauses where the hand must hold still — it holds something in a tight fit, or grasps a part
    that a precise place aims with (the continuous style's slow phase then stays within
    SLOW_REACH_TIGHT)."""

    start: np.ndarray
    start_yaw: float
    moves: list[Move] = field(default_factory=list)
    gripper: list[tuple[float, float]] = field(default_factory=list)
    duration: float = 0.0
    # Times (s) at which the hand must hold still: a slow phase there strays SLOW_REACH_TIGHT.
    tight: list[float] = field(default_factory=list)

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Intended positions (len(t), 3) and yaws (len(t),) at times ``t``."""
        position = np.repeat(self.start[None], len(t), axis=0)
        yaw = np.full(len(t), self.start_yaw)
        for move in self.moves:
            position += move.displacement(t)
            yaw += move.turned(t)
        return position, yaw

    def tilts(self, t: np.ndarray) -> np.ndarray | None:
        """The tool's tilt at times ``t`` as rotation vectors (len(t), 3), rad in the base frame,
        applied on top of the yawed downward orientation (the moves' tilts add as rotation
        vectors); None when no move tilts."""
        tilting = [m for m in self.moves if m.tilt != 0.0]
        if not tilting:
            return None
        return sum((m.tilted(t) for m in tilting), np.zeros((len(t), 3)))

    def orientations(self, t: np.ndarray, yaws: np.ndarray | None = None) -> np.ndarray:
        """Intended tool orientations (len(t), 4) wxyz at times ``t``, without tremor: pointing
        down, turned to the yaw (``yaws`` from :meth:`at`, when already computed) and tilted."""
        yaws = self.at(t)[1] if yaws is None else yaws
        yawed = np.stack([np.cos(yaws / 2), 0 * yaws, 0 * yaws, np.sin(yaws / 2)], axis=1)
        held = quat_multiply(yawed, DOWN)
        tilts = self.tilts(t)
        return held if tilts is None else quat_multiply(rotation_from_vector(tilts), held)

    def end_position(self) -> np.ndarray:
        return self.start + sum((m.controls[-1] for m in self.moves), np.zeros(3))

    def end_yaw(self) -> float:
        return self.start_yaw + sum(m.turn for m in self.moves)

    @property
    def motion_end(self) -> float:
        return max((m.end for m in self.moves), default=0.0)


def slowed_down(plan: Plan, rng: np.random.Generator) -> Plan:
    """``plan`` in the continuous style: every pause between its first and last motion filled by a
    :class:`SlowPhase`, at a speed drawn from SLOW_FRACTION of the slower neighbour's peak (less
    where SLOW_REACH and SLOW_MAX_HZ bound it), never zero; the timing and the gripper commands
    stay as planned."""

    def peak(m: Move) -> float:
        return 1.875 * m.length / m.duration  # a minimum-jerk bell's peak

    moving = sorted((m for m in plan.moves if peak(m) >= TRANSLATING), key=lambda m: m.start)
    spans: list[list] = []  # merged [start, end, first move, last move]
    for m in moving:
        if spans and m.start <= spans[-1][1]:
            if m.end > spans[-1][1]:
                spans[-1][1], spans[-1][3] = m.end, m
        else:
            spans.append([m.start, m.end, m, m])
    for before, after in zip(spans[:-1], spans[1:], strict=False):
        prev, nxt = before[3], after[2]
        begin, end = before[1] - SLOW_RAMP, after[0] + SLOW_RAMP
        speed = rng.uniform(*SLOW_FRACTION) * min(peak(prev), peak(nxt))
        distance = speed * (end - begin - SLOW_RAMP)
        tight = any(before[1] <= t <= after[0] for t in plan.tight)
        reach = SLOW_REACH_TIGHT if tight else SLOW_REACH
        # As many figures as the distance needs at that reach, but at most SLOW_MAX_HZ of them:
        # a hand does not shake; in a tight fit it then barely moves.
        most = max(1, int(SLOW_MAX_HZ * (end - begin)))
        loops = min(max(1, int(np.ceil(distance / (FIGURE_OF_EIGHT * reach)))), most)
        distance = min(distance, FIGURE_OF_EIGHT * reach * loops)
        # The figure starts and ends heading along the horizontal directions in which the hand
        # arrives and leaves, so that the overlapping velocities never cancel; arriving and
        # leaving (nearly) vertically, its wide axis lies along the finger pads (the TCP's x).
        arrive = np.diff(prev.displacement(np.array([prev.end - 0.05, prev.end])), axis=0)[0]
        leave = nxt.displacement(np.array([nxt.start + 0.05]))[0]
        heading = _horizontal(arrive) + _horizontal(leave)
        if np.linalg.norm(heading) >= 0.2:
            h = np.arctan2(heading[1], heading[0])
            across, along = _unit(h - np.pi / 4), _unit(h + np.pi / 4)
        else:
            yaw = float(plan.at(np.array([before[1]]))[1][0])
            across, along = _unit(yaw), _unit(yaw + np.pi / 2)
        size = distance / (FIGURE_OF_EIGHT * loops)
        plan.moves.append(SlowPhase(begin, end - begin, size, loops, across, along))
    return plan


def _unit(angle: float) -> np.ndarray:
    return np.array([np.cos(angle), np.sin(angle), 0.0])


def _horizontal(step: np.ndarray) -> np.ndarray:
    """The horizontal part (2,) of the direction of ``step`` (3,), zero for no step."""
    norm = float(np.linalg.norm(step))
    return step[:2] / norm if norm > 1e-12 else np.zeros(2)


def start_plan(robot: SimRobot) -> Plan:
    """An empty plan from where the robot's TCP is now, at yaw 0."""
    return Plan(start=robot.ee_pose().position.copy(), start_yaw=0.0)


def duration_for(distance: float, peak_speed: float) -> float:
    """Duration (s) of a minimum-jerk motion over ``distance`` m peaking at ``peak_speed`` m/s."""
    return max(0.4, 1.875 * distance / peak_speed)


def paced(start: float, controls, peak_speed: float, turn: float = 0.0, skew: float = 1.0) -> Move:
    """A motion from ``start`` along ``controls`` (see Move) lasting what a peak speed of
    ``peak_speed`` m/s over its path needs."""
    length = Move(start, 1.0, controls).length
    return Move(start, duration_for(length, peak_speed), controls, turn, skew)


def lift_controls(up: np.ndarray) -> list:
    """Bézier controls of a retreat to ``up`` (m): up first, drifting sideways on the way."""
    return [np.zeros(3), [0, 0, 0.4 * up[2]], up - [0, 0, 0.3 * up[2]], up]


def finish(plan: Plan, t: float, rng: np.random.Generator, duration_range=DURATION_RANGE) -> Plan:
    """Idle before and after the motions (which end at ``t``), stretched so that the whole plan
    lasts a length drawn from ``duration_range`` s."""
    idle_end = rng.uniform(0.8, 1.8)
    target = rng.uniform(*duration_range)
    extra = max(0.0, target - (t + idle_end))
    lead = rng.uniform(0.3, 0.7) * extra
    plan.moves[:] = [m.shifted(m.start + lead) for m in plan.moves]
    plan.gripper[:] = [(tg + lead, g) for tg, g in plan.gripper]
    plan.tight[:] = [tt + lead for tt in plan.tight]  # they mark pauses between the moves
    plan.duration = t + lead + idle_end + (extra - lead)
    return plan


def release_and_leave(
    plan: Plan, t: float, rng: np.random.Generator, pause=(0.25, 0.5), duration_range=DURATION_RANGE
) -> Plan:
    """The usual ending from ``t`` on: rest ``pause`` s, open, rest; retreat up about 15 cm,
    drifting back a little; then :func:`finish`."""
    t = gripper_in_pause(plan, t, rng, 0.0, pause)
    up = np.array([-abs(rng.normal(0, 0.02)), rng.normal(0, 0.02), rng.uniform(0.13, 0.17)])
    plan.moves.append(paced(t, lift_controls(up), rng.uniform(0.15, 0.3)))
    return finish(plan, plan.motion_end, rng, duration_range)


def gripper_in_pause(
    plan: Plan,
    t: float,
    rng: np.random.Generator,
    value: float,
    pause=(0.25, 0.5),
    settle=(0.25, 0.5),
) -> float:
    """Rest ``pause`` s from ``t``, set the gripper to ``value`` (1 closed, 0 open), rest while the
    fingers settle (0.45 s plus ``settle`` s); the time then."""
    t += rng.uniform(*pause)
    plan.gripper.append((t, value))
    t += 0.45 + rng.uniform(*settle)  # 0.45 + settle first: the float sum as before
    return t


def grasp_in_pause(
    plan: Plan,
    t: float,
    rng: np.random.Generator,
    settle=(0.25, 0.5),
    mistakes: frozenset[str] = frozenset(),
    mistake_rng: np.random.Generator | None = None,
    nudge: Callable[[np.random.Generator], np.ndarray] | None = None,
) -> float:
    """The grasp after the reach (the plan's last move) ending at ``t``: rest, close, rest while
    the fingers settle; the time then. A novice's ``mistakes`` (drawn from ``mistake_rng``):
    "merged_grasp" closes while the arm still arrives and moves on before it has stopped (reach
    and grasp one motion, no pause); "regrasp", unhappy with the grasp, opens, moves the gripper
    by ``nudge(mistake_rng)`` (m) and closes again."""
    pause, settle_time = rng.uniform(0.25, 0.5), rng.uniform(*settle)
    if mistakes and mistake_rng is None:
        raise SimulationError(f"a novice's mistakes {sorted(mistakes)} need their own generator")
    mrng = mistake_rng if mistake_rng is not None else rng  # drawn from only for mistakes
    if "merged_grasp" in mistakes:
        reach = plan.moves[-1]
        plan.gripper.append((reach.end - mrng.uniform(0.3, 0.4), 1.0))
        t = reach.end - mrng.uniform(0.0, 0.1)
    else:
        t += pause
        plan.gripper.append((t, 1.0))
        t += 0.45 + settle_time
    if "regrasp" in mistakes:
        if nudge is None:
            raise SimulationError("a re-grasp needs the script's nudge of the gripper")
        t += mrng.uniform(0.1, 0.4)
        plan.gripper.append((t, 0.0))
        t += 0.5
        shift = nudge(mrng)
        plan.moves.append(Move(t, 0.6, [np.zeros(3), shift / 3, 2 * shift / 3, shift]))
        t += 0.6 + mrng.uniform(0.2, 0.4)
        plan.gripper.append((t, 1.0))
        t += 0.45 + mrng.uniform(0.25, 0.5)
    return t


def hand_outline(robot: SimRobot, per_circle: int = 16) -> np.ndarray:
    """(n, 3) m, points on the gripper's surface in the TCP frame: the corners of its boxes and
    the rims of its cylinders (palm, coupling, finger links and pads). Where a tilted hand
    reaches is where these points go."""
    m, d = robot.model, robot.data
    tcp = robot.model.site("tcp").id
    origin, frame = d.site_xpos[tcp], d.site_xmat[tcp].reshape(3, 3)
    bodies = {m.body(b).id for b in ("gripper", "left_finger", "right_finger")}
    signs = np.array([(i, j, k) for i in (-1, 1) for j in (-1, 1) for k in (-1, 1)], float)
    around = np.linspace(0.0, 2 * np.pi, per_circle, endpoint=False)
    points = []
    for g in range(m.ngeom):
        if m.geom_bodyid[g] not in bodies:
            continue
        size = m.geom_size[g]
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            local = signs * size
        elif m.geom_type[g] == mujoco.mjtGeom.mjGEOM_CYLINDER:
            rim = np.column_stack([size[0] * np.cos(around), size[0] * np.sin(around)])
            local = np.vstack(
                [np.column_stack([rim, np.full(per_circle, h)]) for h in (-size[1], size[1])]
            )
        else:
            continue
        world = d.geom_xpos[g] + local @ d.geom_xmat[g].reshape(3, 3).T
        points.append((world - origin) @ frame)
    return np.vstack(points)


def fingers_straddle(start: np.ndarray, reach: Move, over: np.ndarray, top: float) -> bool:
    """True when the open fingertips of a ``reach`` from ``start`` (m) pass below ``top`` (m, plus
    1 cm) only with the TCP within STRADDLE_TOLERANCE (xy) of ``over``."""
    t = np.linspace(reach.start, reach.end, 300)
    p = start + reach.displacement(t)
    low = p[:, 2] - FINGERTIP_BELOW_TCP < top + 0.01
    off = np.linalg.norm(p[:, :2] - over[:2], axis=1)
    return bool(np.all(off[low] <= STRADDLE_TOLERANCE))


def held_inside(
    start: np.ndarray,
    transport: Move,
    box: Pose,
    rim: float,
    below_tcp: float,
    reach: float,
    inner_half,
) -> bool:
    """True when an object held ``below_tcp`` m under the TCP of a ``transport`` from ``start``
    goes below ``rim`` (m, height) only with its footprint (``reach`` m about its centre) inside
    ``box``'s ``inner_half`` (m, x and y in the box's frame)."""
    t = np.linspace(transport.start, transport.end, 300)
    p = start + transport.displacement(t)
    low = p[:, 2] - below_tcp < rim
    local = (p[low] - box.position) @ quat_to_matrix(box.quaternion)
    hx, hy = inner_half
    return bool(np.all((np.abs(local[:, 0]) <= hx - reach) & (np.abs(local[:, 1]) <= hy - reach)))


def first_clear_move(
    plan: Plan,
    t: float,
    rng: np.random.Generator,
    controls_at,
    ok,
    peak: float,
    turn: float,
    turn_sd: float | None = None,
    turn_each_try: bool = False,
    skew_once: bool = False,
    heights=(0.07, 0.12),
    step: float = 0.02,
    stop: float = 0.3,
) -> Move:
    """The first motion from ``t`` along ``controls_at(h)`` (which may draw) that ``ok`` accepts,
    trying heights ``h`` from one drawn from ``heights`` up by ``step`` below ``stop`` (m), at
    ``peak`` m/s, turning ``turn`` rad (plus a draw of ``turn_sd`` rad, once or, with
    ``turn_each_try``, in every try); a skew drawn once (``skew_once``) or in every try. Appended
    to the plan. Draws, in order: the skew once, the turn once, the first height, then per try
    whatever ``controls_at`` draws, the turn, the skew."""
    skew = float(rng.uniform(0.9, 1.1)) if skew_once else 1.0
    if turn_sd is not None and not turn_each_try:
        turn = turn + rng.normal(0, turn_sd)
    for h in np.arange(rng.uniform(*heights), stop, step):
        controls = controls_at(h)
        turn_now = turn + rng.normal(0, turn_sd or 0.0) if turn_each_try else turn
        move = paced(t, controls, peak, turn_now, skew if skew_once else rng.uniform(0.9, 1.1))
        if ok(move):
            break
    plan.moves.append(move)
    return move


def reach_from_above(
    plan: Plan,
    t: float,
    rng: np.random.Generator,
    grasp: np.ndarray,
    top: float,
    over: np.ndarray,
    **search,
) -> Move:
    """The reach from the plan's end (its start) to ``grasp`` (m, from there): swinging a little
    sideways, over the grasp point and down onto it from above, the approach height the lowest at
    which the open fingertips pass below ``top`` only over ``over`` (see
    :func:`fingers_straddle`); peak speed 0.25–0.45 m/s; ``search`` as of
    :func:`first_clear_move`."""
    lateral = np.array([*rng.normal(0, 0.03, 2), rng.uniform(-0.02, 0.03)])
    peak = rng.uniform(0.25, 0.45)
    start = plan.end_position()
    return first_clear_move(
        plan,
        t,
        rng,
        lambda a: [np.zeros(3), 0.4 * grasp + lateral, grasp + [0, 0, a], grasp],
        lambda reach: fingers_straddle(start, reach, over, top),
        peak,
        **search,
    )


def reach_square(
    plan: Plan,
    t: float,
    rng: np.random.Generator,
    obj: Pose,
    top: float,
    above: float | tuple[float, float] = (0.0, 0.004),
    facing: float | None = None,
    **search,
) -> tuple[Move, np.ndarray]:
    """The reach (:func:`reach_from_above`) to grasp ``obj`` (its pose) from above at its frame's
    origin, give or take 1 mm sideways, and ``above`` m up (drawn from that range if a pair), the
    fingers turning square to two of its faces, those nearest the heading ``facing`` (rad; default
    the plan's start); and the grasp point (m, from the plan's start). Draws, in order: the
    sideways offset, the height, then the reach's."""
    grasp_yaw = nearest_equivalent(
        yaw_of(obj.quaternion), plan.start_yaw if facing is None else facing, np.pi / 2
    )
    aside = rng.normal(0, 0.001, 2)
    up = rng.uniform(*above) if isinstance(above, tuple) else above
    grasp = obj.position + [*aside, up] - plan.start
    reach = reach_from_above(
        plan, t, rng, grasp, top, obj.position, turn=grasp_yaw - plan.start_yaw, **search
    )
    return reach, grasp


def lift_and_carry(
    plan: Plan,
    t: float,
    rng: np.random.Generator,
    place: np.ndarray,
    ok,
    lift_height=(0.10, 0.16),
    lower_sd: float = 0.01,
    **search,
) -> Move:
    """The transport from the plan's end to ``place`` (m, from there) in one motion: lift
    ``lift_height`` m (drifting a little), carry, and lower onto ``place`` from a height above
    it, the lowest that ``ok(move)`` accepts; peak speed 0.3–0.5 m/s; ``search`` as of
    :func:`first_clear_move`."""
    lift = np.array([*rng.normal(0, 0.015, 2), rng.uniform(*lift_height)])
    peak = rng.uniform(0.3, 0.5)

    def controls_at(above: float) -> list:
        lower = np.array([*rng.normal(0, lower_sd, 2), above])
        return [np.zeros(3), lift, place + lower, place]

    return first_clear_move(plan, t, rng, controls_at, ok, peak, **search)


def nearest_equivalent(angle: float, reference: float, period: float) -> float:
    """``angle`` + k·period closest to ``reference``."""
    return angle + period * np.round((reference - angle) / period)


def _tremor(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray]:
    """Smooth hand tremor: position offsets (n, 3) m and small rotation vectors (n, 3) rad, each a
    sum of random sinusoids in TREMOR_BAND; the position's RMS speed is TREMOR_SPEED."""
    t = np.arange(n) * DT

    def band(scale_speed: bool) -> np.ndarray:
        out = np.zeros((n, 3))
        rate = np.zeros((n, 3))
        for axis in range(3):
            for _ in range(6):
                f = rng.uniform(*TREMOR_BAND)
                a = rng.uniform(0.3, 1.0)
                phase = rng.uniform(0, 2 * np.pi)
                out[:, axis] += a * np.sin(2 * np.pi * f * t + phase)
                rate[:, axis] += a * 2 * np.pi * f * np.cos(2 * np.pi * f * t + phase)
        if scale_speed:
            return out * (TREMOR_SPEED / np.sqrt(np.mean(np.sum(rate**2, axis=1))))
        return out * (TREMOR_TILT / np.sqrt(np.mean(np.sum(out**2, axis=1))))

    return band(scale_speed=True), band(scale_speed=False)


def rotation_from_vector(r: np.ndarray) -> np.ndarray:
    """wxyz quaternions (n, 4) of rotation vectors (n, 3)."""
    angle = np.linalg.norm(r, axis=1, keepdims=True)
    half = angle / 2
    axis = np.divide(r, angle, out=np.zeros_like(r), where=angle > 1e-12)
    return np.hstack([np.cos(half), axis * np.sin(half)])


def _sign_continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternions (n, 4) so that consecutive ones lie in the same hemisphere."""
    q = q.copy()
    flips = np.sign(np.sum(q[1:] * q[:-1], axis=1))
    flips[flips == 0] = 1
    q[1:] *= np.cumprod(flips)[:, None]
    return q


def yaw_of(q: np.ndarray) -> float:
    x_axis = quat_to_matrix(q)[:, 0]
    return float(np.arctan2(x_axis[1], x_axis[0]))


def _demo_layout(task: str, rng: np.random.Generator) -> dict[str, tuple[float, float, float]]:
    """The task's default layout, shifted by a few centimetres and turned a little."""
    layout = {}
    for name, (x, y, yaw) in get_task(task).default_layout:
        dx, dy = rng.uniform(-DEMO_LAYOUT_JITTER, DEMO_LAYOUT_JITTER, 2)
        layout[name] = (x + dx, y + dy, yaw + rng.uniform(-DEMO_YAW_JITTER, DEMO_YAW_JITTER))
    return layout


# task -> its demonstrator script: (robot, rng, mistakes, mistake_rng) -> Plan. The script plans
# from the robot's initial state; draws for the expert come from ``rng``, those for a novice's
# mistakes from ``mistake_rng``, so that a novice's demonstration differs from the expert's only there.
Planner = Callable[[SimRobot, np.random.Generator, frozenset, np.random.Generator], Plan]
ExpertScript = Callable[[SimRobot, np.random.Generator], Plan]
"""A script without mistakes: (robot, rng) -> Plan."""
_PLANNERS: dict[str, Planner] = {}
_NOVICE: set[str] = set()  # the tasks whose script makes every one of NOVICE_MISTAKES


def register_demonstrator(task: str, script: ExpertScript) -> None:
    """Make ``cobt record TASK`` use ``script``, an expert's (task modules under
    ``cobt.sim.demonstrators``); there is no novice of the task."""
    _PLANNERS[task] = lambda robot, rng, mistakes, mistake_rng: script(robot, rng)


def register_novice_demonstrator(task: str, planner: Planner) -> None:
    """Make ``cobt record TASK [--novice]`` use ``planner``, which makes every one of
    NOVICE_MISTAKES it is given."""
    _PLANNERS[task] = planner
    _NOVICE.add(task)


def demonstrators() -> tuple[str, ...]:
    """The tasks that have a demonstrator script (``cobt.sim`` imports them all)."""
    return tuple(_PLANNERS)


def record(
    task: str = "pick_place",
    seed: int = 0,
    novice: bool = False,
    style: str = "paused",
    advance: Callable[[str, int, int], None] | None = None,
) -> Recording:
    """Demonstrate ``task`` on a fresh simulated robot and record it (500 Hz).

    ``style`` (STYLES): "paused" rests while the gripper acts; "continuous" replaces each pause
    between the first and last motion by a slow-down that never stops (:func:`slowed_down`,
    drawn from its own generator: the paused recording of a seed is unchanged by the style's
    existence). A ``novice`` makes one or two of the pilot study's mistakes (NOVICE_MISTAKES, drawn by the
    seed; listed in ``Recording.mistakes``) but still gets the task done. Raises SimulationError if
    the demonstration did not accomplish the task. ``advance("recording", samples done, samples)``
    is told how far the recording is, every simulated half second.
    """
    get_task(task)
    if style not in STYLES:
        raise SimulationError(f"unknown style {style!r}; valid styles: {', '.join(STYLES)}")
    if task not in demonstrators():
        raise SimulationError(
            f"no demonstrator script for task {task!r}; scripted tasks: {', '.join(_PLANNERS)}"
        )
    rng = np.random.default_rng(seed)
    mistake_rng = np.random.default_rng([seed, 1])
    mistakes: frozenset[str] = frozenset()
    if novice and task not in _NOVICE:
        raise SimulationError(
            f"no novice demonstrator for task {task!r}; novice tasks: {', '.join(sorted(_NOVICE))}"
        )
    if novice:
        count = int(mistake_rng.integers(1, 3))
        mistakes = frozenset(mistake_rng.choice(NOVICE_MISTAKES, size=count, replace=False))
    layout = _demo_layout(task, rng)
    robot = SimRobot(task, layout, seed=seed)
    plan = _PLANNERS[task](robot, rng, mistakes, mistake_rng)
    if style == "continuous":
        plan = slowed_down(plan, np.random.default_rng([seed, 2]))

    n = int(round(plan.duration / DT))
    times = np.arange(1, n + 1) * DT  # the command for the step that ends at each sample time
    positions, yaws = plan.at(times)
    shake, wobble = _tremor(rng, n)
    # The hand takes hold of the robot: its tremor fades in over the first 0.3 s.
    fade = np.clip(times / 0.3, 0.0, 1.0)[:, None]
    positions += fade * shake
    commands = quat_multiply(rotation_from_vector(fade * wobble), plan.orientations(times, yaws))
    gripper_at = sorted((int(round(t / DT)), g) for t, g in plan.gripper)

    names = robot.object_names
    t_out = np.empty(n + 1)
    ee = np.empty((n + 1, 7))
    grip = np.empty(n + 1)
    joints = np.empty((n + 1, 6))
    objs = {name: np.empty((n + 1, 7)) for name in names}

    def sample(k: int) -> None:
        t_out[k] = robot.time
        ee[k] = robot.ee_pose().as_array()
        grip[k] = robot.gripper()
        joints[k] = robot.joint_positions()
        for name in names:
            objs[name][k] = robot.object_pose(name).as_array()

    sample(0)
    event = 0
    for k in range(n):
        if advance is not None and k % ADVANCE_STEPS == 0:
            advance("recording", k + 1, n + 1)
        while event < len(gripper_at) and gripper_at[event][0] <= k:
            robot.command(gripper=gripper_at[event][1])
            event += 1
        robot.command(Pose(positions[k], commands[k]))
        robot.step()
        sample(k + 1)

    ok, why = success(robot, task)
    if not ok:
        who = "novice" if novice else "scripted"
        how = "" if style == "paused" else f", {style}"
        raise SimulationError(f"the {who} {task} demonstration (seed {seed}{how}) failed: {why}")

    for name in names:
        objs[name] = _tracked(objs[name], rng)
    ee[:, 3:] = _sign_continuous(ee[:, 3:])
    return Recording(
        t_out,
        ee,
        grip,
        objs,
        task,
        seed,
        dict(layout),
        tuple(m for m in NOVICE_MISTAKES if m in mistakes),
        joints,
        style,
    )


def _tracked(poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """What an object tracker reports for true poses (n, 7): small white noise on both parts."""
    out = poses.copy()
    out[:, :3] += rng.normal(0.0, TRACKER_NOISE / np.sqrt(3), (len(out), 3))
    tilt = rotation_from_vector(rng.normal(0.0, TRACKER_TILT / np.sqrt(3), (len(out), 3)))
    q = quat_multiply(tilt, out[:, 3:])
    out[:, 3:] = _sign_continuous(q / np.linalg.norm(q, axis=1, keepdims=True))
    return out


CSV_POSE_SUFFIXES = ("x", "y", "z", "qw", "qx", "qy", "qz")


def csv_header(rec: Recording) -> list[str]:
    """The design §2 column names of a recording."""
    cols = ["t", *(f"ee_{s}" for s in CSV_POSE_SUFFIXES), "gripper"]
    for name in rec.objects:
        cols += [f"{name}_{s}" for s in CSV_POSE_SUFFIXES]
    return cols


def write_csv(rec: Recording, path: str | Path) -> None:
    """Write the recording in the design §2 CSV format, one row per control step."""
    table = np.hstack([rec.t[:, None], rec.ee, rec.gripper[:, None], *rec.objects.values()])
    with open(path, "w", newline="") as f:
        f.write(",".join(csv_header(rec)) + "\n")
        np.savetxt(f, table, delimiter=",", fmt="%.6f")
