"""One trial in simulation (design §10): a fresh scene with the objects placed at random (seeded),
a skill or a composite executed by :func:`cobt.executor.execute`, the outcome judged from the
physics by the task's success check, every failure named by its kind.

A single skill's trial places the target and the goal with the task's sampler, in the
demonstrated direction or (``reverse``) against it; a composite's trial places every object of
the task at random (no reverse direction) and is judged piece by piece
(:func:`composite_success`), and by the task's own check where the evaluation asks for it.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import py_trees
from py_trees.common import Status

from ..errors import ExecutionError, SimulationError
from ..executor import execute
from ..primitives import DMP_DT
from ..skill import Skill
from . import model as mdl
from . import tasks
from .cell import CellModel, cell_model, object_sizes, observed_robot, size_rng
from .reactive import ReactiveHarness
from .robot import SimRobot

SETTLE_S = 0.6  # s of physics after the tree ends, before the outcome is judged
PLACE_TOLERANCE_M = 0.02  # design §10: each kit piece within 2 cm of its place

# Why a trial failed (TrialResult.failure).
SLIPPED = "object slipped"  # the held target left the closed gripper
# the IK found no motion within the joint limits, or the arm fell behind its command with a
# joint at its limit
JOINT_LIMIT = "joint limit"
TIMEOUT = "timeout"  # the tree was still running at the time limit
WRONG_FINAL_STATE = "wrong final state"  # the tree finished, the task's success check disagrees
SIMULATION = "simulation error"  # anything else the simulation refused
PHYSICS_FAULT = "physics fault"  # an object fell off the table or moved faster than a hand can
MISSED_MOVE = "reactive move missing"  # a reactive trial's planned move did not happen
KNOCKED = "object knocked"  # the arm or what it carries moved an object it was not handling

# A physics fault (design §10): no object is moved this fast by a person or by the arm (the TCP
# is limited to about 1 m/s), and none of the tasks' objects belongs below the table top.
FAULT_SPEED = 3.0  # m/s
FAULT_SPIN = 60.0  # rad/s
FAULT_DROP_M = 0.1  # m below the table top

# A knock (KnockWatch): after the arm or the object it carries touched an object the tree is not
# handling, that object moved this far or tipped this much within KNOCK_WINDOW_S.
KNOCK_M = 0.01  # m
KNOCK_TILT = np.radians(20.0)  # rad
KNOCK_WINDOW_S = 1.0  # s

# Placements drawn for a trial before one has no two objects overlapping (wider areas, sizes).
LAG_M = 0.05  # m the TCP may fall behind its command before a failed trial's reason says so
LIMIT_MARGIN = 0.02  # rad from a joint's limit at which it counts as at the limit
START_ATTEMPTS = 100

Perturb = Callable[[SimRobot, py_trees.behaviour.Behaviour, int], None]


@dataclass(frozen=True)
class TrialResult:
    """One trial: ``seed``, whether it succeeded (judged from the physics), why, ``sim_time_s``,
    ``wall_time_s``, ``ticks``; for a failure, ``failure`` names its kind (SLIPPED, JOINT_LIMIT,
    TIMEOUT, WRONG_FINAL_STATE, SIMULATION, PHYSICS_FAULT, KNOCKED, MISSED_MOVE) and ``reason`` gives the details; ``moves`` what a
    reactive harness did, in order."""

    seed: int
    reverse: bool
    success: bool
    reason: str
    sim_time_s: float
    wall_time_s: float
    ticks: int
    failure: str = ""
    moves: tuple[str, ...] = field(default=())

    def as_dict(self) -> dict:
        return {**self.__dict__, "moves": list(self.moves)}


class PhysicsFault(SimulationError):
    """An object left the table or moved faster than anything in the cell could move it."""


def physics_fault(robot: SimRobot) -> str | None:
    """What is physically wrong with the scene now, else None (see FAULT_SPEED …)."""
    for name in robot.free_objects:
        position = robot.object_pose(name).position
        speed, spin = (float(np.linalg.norm(v)) for v in robot.object_velocity(name))
        if position[2] < mdl.TABLE_TOP_Z - FAULT_DROP_M:
            return f"{name} fell off the table (now at {np.round(position, 2).tolist()} m)"
        if speed > FAULT_SPEED or spin > FAULT_SPIN:
            return (
                f"{name} moves at {speed:.1f} m/s, {spin:.1f} rad/s at "
                f"{np.round(position, 2).tolist()} m: faster than the cell can move it"
            )
    return None


def start_overlap(robot: SimRobot) -> str | None:
    """Which two objects (an object's loose bodies, "NAME/...", count as it) interpenetrate in
    the scene as placed, else None."""
    import mujoco

    m, d = robot.model, robot.data
    mujoco.mj_forward(m, d)
    owners = {}
    for name in robot.free_objects:
        root = m.body(name).id
        owners.update({b: name for b in range(m.nbody) if int(m.body_rootid[b]) == root})
        owners.update({b: name for b in range(m.nbody) if m.body(b).name.startswith(f"{name}/")})
    for c in d.contact[: d.ncon]:
        a, b = (owners.get(int(m.geom_bodyid[g])) for g in (c.geom1, c.geom2))
        if a is not None and b is not None and a != b and c.dist < 0:
            return f"{a} and {b} overlap by {-c.dist * 1000:.1f} mm"
    return None


class SlipWatch:
    """Notices the target leaving a closed gripper: held (gripper closed, TCP within the grounding
    threshold of the target), then, with the gripper still closed, the TCP beyond twice that."""

    def __init__(self, skill: Skill):
        self.target = skill.target
        self.near = skill.grounder.threshold
        self.closed_above = skill.grounder.gripper_threshold
        self.held = False
        self.slipped_at: float | None = None

    def __call__(self, robot: SimRobot) -> None:
        closed = robot.gripper() > self.closed_above
        d = float(
            np.linalg.norm(robot.ee_pose().position - robot.object_pose(self.target).position)
        )
        if not closed:
            self.held = False
        elif d <= self.near:
            self.held = True
        elif self.held and d > 2 * self.near and self.slipped_at is None:
            self.slipped_at = robot.time
            self.held = False


class LagWatch:
    """Notices the arm falling behind its command: the worst moment the TCP was more than LAG_M
    from its commanded position, and the joints then within LIMIT_MARGIN of a limit (a wrist
    that has turned as far as it can does not follow a command to turn further)."""

    def __init__(self, robot: SimRobot):
        ids = [robot.model.joint(name).id for name in mdl.JOINT_NAMES]
        self.low, self.high = robot.model.jnt_range[ids].T
        self.lag = LAG_M
        self.at: float | None = None
        self.limited: tuple[str, ...] = ()

    def __call__(self, robot: SimRobot) -> None:
        lag = float(np.linalg.norm(robot.target_pose().position - robot.ee_pose().position))
        if lag > self.lag:
            q = robot.joint_positions()
            at_limit = (q - self.low < LIMIT_MARGIN) | (self.high - q < LIMIT_MARGIN)
            self.lag, self.at = lag, robot.time
            self.limited = tuple(n for n, hit in zip(mdl.JOINT_NAMES, at_limit, strict=True) if hit)

    def reason(self) -> str:
        """What the watch saw, for a failed trial's reason ("" when the arm kept up)."""
        if self.at is None:
            return ""
        limits = f", {' and '.join(self.limited)} at its limit" if self.limited else ""
        return (
            f"at t={self.at:.1f} s the TCP was {self.lag * 100:.0f} cm behind its command{limits}"
        )


def handled_target(
    tip: py_trees.behaviour.Behaviour | None, skills: Sequence[Skill], composite: bool
) -> Skill | None:
    """The skill whose action ``tip`` is (a single skill: that one; a composite: the part whose
    subtree holds it, named as the composite names its parts), else None."""
    if not composite:
        return skills[0]
    parts = {f"{i}. {s.name}: {s.target} -> {s.goal}": s for i, s in enumerate(skills, start=1)}
    node = tip
    while node is not None:
        if node.name in parts:
            return parts[node.name]
        node = node.parent
    return None


class KnockWatch:
    """Notices the arm, or the object it carries, knocking an object the tree is not handling:
    a contact (seen at a tick) of an arm geom, or of the running part's target while the gripper
    is closed, with another free object, after which that object moves more than KNOCK_M or tips
    more than KNOCK_TILT within KNOCK_WINDOW_S. The running part's target (and the object it
    belongs to: a drawer's cabinet) is handled, not knocked. ``first`` is (time s, what touched
    it, the object, how far it had moved m and tipped rad when that was seen, and when) of the
    first knock; ``forget()``
    drops the contacts being watched (a reactive move teleports objects)."""

    def __init__(self, robot: SimRobot, skills: Sequence[Skill], composite: bool):
        m = robot.model
        self.skills, self.composite = list(skills), composite
        self.arm_root = m.body("base").id
        self.roots = {m.body(n).id: n for n in robot.free_objects}
        self.closed_above = self.skills[0].grounder.gripper_threshold
        self.pending: dict[str, tuple[float, str, np.ndarray, np.ndarray]] = {}
        self.first: tuple[float, str, str, float, float, float] | None = None

    def forget(self) -> None:
        self.pending.clear()

    def _root(self, robot: SimRobot, name: str) -> str:
        body = robot.model.body(name).id
        return self.roots.get(int(robot.model.body_rootid[body]), name)

    def __call__(self, robot: SimRobot, tip: py_trees.behaviour.Behaviour | None) -> None:
        if self.first is not None:
            return
        m, d, now = robot.model, robot.data, robot.time
        part = handled_target(tip, self.skills, self.composite)
        handled = set() if part is None else {part.target, self._root(robot, part.target)}
        carried = part.target if part is not None else None
        carrying = carried is not None and robot.gripper() > self.closed_above
        # Only a contact with the arm, or with the carried target, can start a knock: those are
        # picked out in one array operation (most contacts, objects on the table, are neither),
        # then looked at one by one in MuJoCo's order.
        actors = [self.arm_root]
        if carrying:
            actors += [b for b, name in self.roots.items() if name in handled]
        roots = m.body_rootid[m.geom_bodyid[d.contact.geom]]  # (ncon, 2)
        touched = roots == actors[0]
        for actor in actors[1:]:  # np.isin's set logic costs more than these few comparisons
            touched |= roots == actor
        touching = np.flatnonzero(touched.any(axis=1))
        for k in touching.tolist():
            c = d.contact[k]
            bodies = [int(b) for b in roots[k]]
            for this, other, geom in ((0, 1, c.geom2), (1, 0, c.geom1)):
                hit = self.roots.get(bodies[this])
                if hit is None or hit in handled or hit in self.pending:
                    continue
                by = self.roots.get(bodies[other])
                if bodies[other] == self.arm_root:
                    what = m.geom(geom).name or m.body(m.geom_bodyid[geom]).name
                elif carrying and by is not None and by in handled:
                    what = f"the carried {carried}"
                else:
                    continue
                pose = robot.object_pose(hit)
                self.pending[hit] = (now, what, pose.position, pose.quaternion)
        for name, (t0, what, position, quaternion) in list(self.pending.items()):
            pose = robot.object_pose(name)
            moved = float(np.linalg.norm(pose.position - position))
            tipped = 2 * float(np.arccos(min(1.0, abs(float(np.dot(pose.quaternion, quaternion))))))
            if moved > KNOCK_M or tipped > KNOCK_TILT:
                self.first = (t0, what, name, moved, tipped, now)
                return
            if now - t0 > KNOCK_WINDOW_S:
                del self.pending[name]

    def describe(self) -> str:
        if self.first is None:
            return ""
        t0, what, name, moved, tipped, seen = self.first
        return (
            f"{what} hit the {name} at t={t0:.2f} s, which by t={seen:.2f} s had moved "
            f"{moved * 100:.1f} cm and tipped {np.degrees(tipped):.0f} deg"
        )


def composite_success(robot: SimRobot, skills: Sequence[Skill]) -> tuple[bool, str]:
    """Judged from the physics: every target resting within PLACE_TOLERANCE_M of its adapted goal
    position (its reference's live pose ∘ the adapted goal offset), the gripper open and the TCP
    clear of every target."""
    problems, placed = [], []
    tcp = robot.ee_pose().position
    for s in skills:
        where = robot.object_pose(s.target).position
        goal = s.grounder.goal_position(robot.object_pose(s.goal))
        off = float(np.linalg.norm(where - goal))
        speed, spin = (float(np.linalg.norm(v)) for v in robot.object_velocity(s.target))
        if off > PLACE_TOLERANCE_M:
            problems.append(
                f"{s.target} is {off * 100:.1f} cm from its place "
                f"(tolerance {PLACE_TOLERANCE_M * 100:.0f} cm)"
            )
        if speed > tasks.REST_SPEED or spin > tasks.REST_ANGULAR_SPEED:
            problems.append(f"{s.target} still moving ({speed:.3f} m/s, {spin:.2f} rad/s)")
        clearance = float(np.linalg.norm(tcp - where))
        if clearance <= tasks.TCP_CLEARANCE:
            problems.append(f"TCP only {clearance * 100:.1f} cm from {s.target}")
        placed.append(f"{s.target} {off * 100:.1f} cm")
    if robot.gripper() > tasks.OPEN_BELOW:
        problems.append(f"gripper not open (closedness {robot.gripper():.2f})")
    if problems:
        return False, "; ".join(problems)
    return True, "every piece resting at its place: " + ", ".join(placed) + ", gripper open"


def trial_verdict(
    robot: SimRobot,
    skills: Sequence[Skill],
    task: str,
    judge_task: bool = False,
    judge_places: bool = True,
) -> tuple[bool, str]:
    """A composite trial's success and reason: :func:`composite_success`, and with ``judge_task``
    the task's own success check too; with ``judge_places`` False as well, the task's check alone
    decides and the distances to the composed places are only reported."""
    ok, why = composite_success(robot, skills)
    if not judge_task:
        return ok, why
    task_ok, task_why = tasks.success(robot, task)
    if judge_places:
        return ok and task_ok, f"{why}; {task}: {task_why}"
    return task_ok, f"{task}: {task_why} (composed places, not judged: {why})"


def scene_placements(
    task: str, rng: np.random.Generator, area: tasks.StartArea = tasks.WORKSPACE
) -> dict[str, tuple[float, float, float]]:
    """Random (x, y, yaw) of every object of ``task`` on the table, for a composite's trial: the
    task's own sampler (``TaskSpec.sampler``) when it has one, else inside ``area``, every two
    at least ``MIN_SEPARATION`` apart, yaws within ±``area.max_yaw`` (the single-skill trial rules,
    applied to all objects of a multi-object scene)."""
    spec = tasks.get_task(task)
    if spec.sampler is not None:  # the task's own rules (kitting: pieces clear of the tray)
        return tasks.sample_placements(task, rng, area=area)
    names = spec.object_names
    for _ in range(10_000):
        xy = rng.uniform(area.lower, area.upper, (len(names), 2))
        gaps = np.linalg.norm(xy[:, None] - xy[None], axis=-1) + np.eye(len(names))
        if gaps.min() >= tasks.MIN_SEPARATION and all(area.reachable(*p) for p in xy):
            yaw = rng.uniform(-area.max_yaw, area.max_yaw, len(names))
            return {
                n: (float(x), float(y), float(a))
                for n, (x, y), a in zip(names, xy, yaw, strict=True)
            }
    raise SimulationError(
        f"could not place the {len(names)} objects of task {task!r} "
        f"{tasks.MIN_SEPARATION} m apart in the workspace"
    )


def run_trial(
    skills: Skill | Sequence[Skill],
    task: str,
    seed: int,
    reverse: bool = False,
    perturb: Perturb | None = None,
    render: str | None = None,
    composite: str | None = None,
    judge_task: bool = False,
    judge_places: bool = True,
    engine: str = "py_trees",
    groot_port: int | None = None,
    cell: CellModel | str = "none",
    frames: Mapping[str, np.ndarray] | None = None,
) -> TrialResult:
    """One trial of a skill (``composite`` None) or of the composite ``composite`` of
    goal-adapted ``skills`` in task ``task``'s scene, seeded by ``seed``.

    ``perturb(robot, root, ticks)`` is called after every tick (reactive trials:
    :class:`cobt.sim.reactive.ReactiveHarness`); ``render`` a .mp4/.png file to draw the trial
    in. A composite is judged by :func:`trial_verdict` (``judge_task``, ``judge_places``); a
    single skill by the task's success check. ``engine`` "py_trees" or "btcpp", ``groot_port``:
    see :func:`cobt.executor.execute`. ``cell``: a perturbation level
    (:data:`cobt.sim.cell.LEVELS`) — the tree then sees the objects through a noisy, late
    tracker and the objects' masses and friction vary; ``frames``: the tracker's constant
    rotation of each named object's frame (wxyz). The success checks judge the true state.
    """
    parts = [skills] if isinstance(skills, Skill) else list(skills)
    rng = np.random.default_rng(seed)
    model = cell_model(cell) if isinstance(cell, str) else cell
    area = model.start_area
    sizes = object_sizes(task, model, size_rng(seed))
    if composite is not None:
        spec = tasks.get_task(task)
        present = (*spec.object_names, *spec.tracked)
        needed = sorted({o for s in parts for o in (s.target, s.goal)} - set(present))
        if needed:
            raise ExecutionError(
                f"composite {composite!r} needs object(s) {', '.join(needed)}, which task {task!r} "
                f"lacks; its objects are {', '.join(present)}"
            )
        reverse = False
    for _ in range(START_ATTEMPTS):
        if composite is None:
            placements = tasks.sample_placements(task, rng, reverse=reverse, area=area)
        else:
            placements = scene_placements(task, rng, area)
        robot = SimRobot(task=task, placements=placements, seed=seed, sizes=sizes)
        # The workspace's own separations keep nominal objects apart; a wider area (larger
        # yaws) or larger objects are checked on the built scene.
        if (area == tasks.WORKSPACE and not sizes) or start_overlap(robot) is None:
            break
    else:
        raise SimulationError(
            f"no start of task {task!r} at seed {seed} without objects overlapping in "
            f"{START_ATTEMPTS} attempts (last: {start_overlap(robot)})"
        )
    observed = observed_robot(robot, model, seed, frames)
    recorder = None
    if render is not None:
        from .render import TrialRecorder  # only when asked

        recorder = TrialRecorder(robot, render)
    wall = time.perf_counter()
    slip = SlipWatch(parts[0]) if composite is None else None
    lag = LagWatch(robot)
    knock = KnockWatch(robot, parts, composite is not None)

    def hook(ticks: int, root: py_trees.behaviour.Behaviour) -> None:
        if (fault := physics_fault(robot)) is not None:
            after = f" (after a knock: {knock.describe()})" if knock.first else ""
            raise PhysicsFault(f"t={robot.time:.2f} s: {fault}{after}")
        if slip is not None:
            slip(robot)
        lag(robot)
        knock(robot, root.tip() if root is not None else None)
        if perturb is not None:
            moves = len(getattr(perturb, "log", ()))
            perturb(robot, root, ticks)
            if len(getattr(perturb, "log", ())) != moves:
                knock.forget()  # the harness moved an object: that is no knock
        if recorder is not None:
            recorder(ticks, root)

    try:
        status, ticks, tip = execute(
            observed, parts, composite, on_tick=hook, engine=engine, groot_port=groot_port
        )
    except SimulationError as exc:
        if composite is not None and not isinstance(exc, PhysicsFault):
            raise
        kind = JOINT_LIMIT if "joint limits" in str(exc) else SIMULATION
        kind = PHYSICS_FAULT if isinstance(exc, PhysicsFault) else kind
        if recorder is not None:
            recorder.save()  # the frames up to the fault: what the sheet is for
        return TrialResult(
            seed,
            reverse,
            False,
            f"{kind}: {exc}",
            round(robot.time, 3),
            round(time.perf_counter() - wall, 3),
            0,
            kind,
            tuple(getattr(perturb, "log", ())),
        )
    robot.command(None, None)
    fault = None
    for _ in range(int(SETTLE_S / DMP_DT)):
        robot.step(int(round(DMP_DT / robot.dt)))
        fault = fault or physics_fault(robot)
        if recorder is not None:
            recorder()
    if recorder is not None:
        recorder.save()
    moves = tuple(getattr(perturb, "log", ()))
    if composite is None:
        ok, why = tasks.success(robot, task)
    else:
        ok, why = trial_verdict(robot, parts, task, judge_task, judge_places)
    failure = ""
    if status != Status.SUCCESS:
        ok, failure = False, TIMEOUT
        why = f"timeout: the tree was still running '{tip}' after {robot.time:.1f} s ({why})"
    elif not ok:
        failure = WRONG_FINAL_STATE
        why = f"wrong final state: {why}" if composite is None else why
    if not ok and lag.at is not None:
        why = f"{why}; {lag.reason()}"
        if lag.limited and failure in (TIMEOUT, WRONG_FINAL_STATE):
            failure, why = JOINT_LIMIT, f"{JOINT_LIMIT}: {why}"
    if slip is not None and not ok and slip.slipped_at is not None:
        failure = SLIPPED
        why = (
            f"object slipped: {parts[0].target} left the closed gripper at "
            f"t={slip.slipped_at:.1f} s ({why})"
        )
    if not ok and knock.first is not None and failure == JOINT_LIMIT:
        why = f"{why}; then {knock.describe()}"  # the arm that could not follow knocked it
    elif not ok and knock.first is not None and failure != SLIPPED:
        failure = KNOCKED
        why = f"object knocked: {knock.describe()} ({why})"
    missed = perturb.missed() if isinstance(perturb, ReactiveHarness) else []
    if ok and missed:
        ok, failure = False, MISSED_MOVE
        why = f"reactive move(s) that did not happen: {'; '.join(missed)} ({why})"
    if fault is not None:
        ok, failure = False, PHYSICS_FAULT
        why = f"physics fault while settling: {fault} ({why})"
    if composite is not None and moves:
        why += " [" + "; ".join(moves) + "]"
    return TrialResult(
        seed,
        reverse,
        bool(ok),
        why,
        round(robot.time, 3),
        round(time.perf_counter() - wall, 3),
        ticks,
        failure,
        moves,
    )
