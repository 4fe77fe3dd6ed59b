"""The executor: ticks a skill's behaviour tree against a live simulated robot.

The tree ticks at 100 Hz (each tick advances the DMP of the running action one step and re-checks
every condition on the way there); the robot's servo runs at 500 Hz between ticks, like UR's RTDE.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import py_trees
from py_trees.common import Status

from .errors import ExecutionError, SimulationError
from .geometry import Pose
from .grounding import GroundedState
from .primitives import DMP_DT
from .skill import Skill
from .tree import TreeMemory, build_tree

SETTLE_S = 0.6


class SimWorld:
    """The tree's view of a :class:`cobt.sim.robot.SimRobot`: grounded states of each skill
    computed from the physics, once per tick."""

    def __init__(self, robot, skills: list[Skill]):
        self.robot = robot
        self.skills = {s.name: s for s in skills}
        for s in skills:
            missing = [o for o in (s.target, s.goal) if o not in robot.object_names]
            if missing:
                raise ExecutionError(
                    f"skill {s.name!r} needs object(s) {', '.join(missing)}, which the scene lacks; "
                    f"the scene has {', '.join(robot.object_names)}"
                )
        self._start_distance = {}
        for s in skills:
            tgt = robot.object_pose(s.target).position
            goal = s.grounder.goal_position(robot.object_pose(s.goal))
            self._start_distance[s.name] = float(np.linalg.norm(tgt - goal))
        self._cache: dict[str, GroundedState] = {}
        self._cache_time = -1.0

    def state(self, skill: str) -> GroundedState:
        if self.robot.time != self._cache_time:
            self._cache.clear()
            self._cache_time = self.robot.time
        st = self._cache.get(skill)
        if st is None:
            s = self.skills[skill]
            gr = s.grounder
            g, ee = gr.gripper_value(self.robot.gripper()), self.robot.ee_pose().position
            target, goal = self.robot.object_pose(s.target).position, self.robot.object_pose(s.goal)
            st = gr.ground(g, ee, target, goal, self._start_distance[skill])
            if not (st.g == "close" and st.e == "near"):
                # On a live robot, design §4's "start" is where the target was last picked up:
                # while it is not held its start distance follows it, so a target that someone
                # moves (or that is put down) nearer its goal is not "near" it.
                self._start_distance[skill] = float(np.linalg.norm(target - gr.goal_position(goal)))
                st = gr.ground(g, ee, target, goal, self._start_distance[skill])
            self._cache[skill] = st
        return st

    def ee_pose(self) -> Pose:
        return self.robot.ee_pose()

    def object_pose(self, name: str) -> Pose:
        return self.robot.object_pose(name)

    def gripper(self) -> float:
        return self.robot.gripper()

    def command(self, pose: Pose | None, gripper: float | None) -> None:
        self.robot.command(pose, gripper)


# Why a trial failed (TrialResult.failure).
SLIPPED = "object slipped"  # the held target left the closed gripper
JOINT_LIMIT = "joint limit"  # the IK found no motion within the joint limits
TIMEOUT = "timeout"  # the tree was still running at the time limit
WRONG_FINAL_STATE = "wrong final state"  # the tree finished, the task's success check disagrees
SIMULATION = "simulation error"  # anything else the simulation refused


@dataclass(frozen=True)
class TrialResult:
    """One trial: ``seed``, whether it succeeded (judged from the physics), why, ``sim_time_s``,
    ``wall_time_s``, ``ticks``; for a failure, ``failure`` names its kind (SLIPPED, JOINT_LIMIT,
    TIMEOUT, WRONG_FINAL_STATE, SIMULATION) and ``reason`` gives the details."""

    seed: int
    reverse: bool
    success: bool
    reason: str
    sim_time_s: float
    wall_time_s: float
    ticks: int
    failure: str = ""

    def as_dict(self) -> dict:
        return dict(self.__dict__)


ENGINES = ("py_trees", "btcpp")


def execute(robot, skill: Skill, max_time_s: float | None = None,
            on_tick: Callable[[int, py_trees.behaviour.Behaviour], None] | None = None,
            engine: str = "py_trees", groot_port: int | None = None) -> tuple[Status, int, str]:
    """Tick the skill's tree until it succeeds or ``max_time_s`` of simulated time pass, in
    py_trees or, with ``engine="btcpp"``, its exported XML in BehaviorTree.CPP
    (:func:`cobt.btcpp.run_in_btcpp`, which publishes to Groot2 on ``groot_port`` if given).

    Returns the final status, the number of ticks, and the name of the node running at the end.
    """
    if engine not in ENGINES:
        raise ExecutionError(f"engine {engine!r} is not one of {', '.join(ENGINES)}")
    demo_time = skill.times[-1] - skill.times[0]
    limit = max_time_s if max_time_s is not None else 2.0 * demo_time + 20.0
    if engine == "btcpp":
        from .btcpp import run_in_btcpp

        return run_in_btcpp([skill], robot, limit, on_tick=on_tick, groot_port=groot_port)
    world = SimWorld(robot, [skill])
    root = build_tree(skill, world, TreeMemory())
    return run_tree(robot, root, limit, on_tick)


def run_tree(robot, root: py_trees.behaviour.Behaviour, limit_s: float,
             on_tick: Callable[[int, py_trees.behaviour.Behaviour], None] | None = None,
             ) -> tuple[Status, int, str]:
    """Tick a tree built against ``robot`` every DMP_DT until it succeeds or ``limit_s`` of
    simulated time pass; the robot's servo steps between ticks. Returns what :func:`execute` does."""
    root.setup_with_descendants()
    steps = max(1, int(round(DMP_DT / robot.dt)))
    t0 = robot.time
    ticks = 0
    status = Status.RUNNING
    while robot.time - t0 < limit_s:
        root.tick_once()
        ticks += 1
        status = root.status
        if on_tick is not None:
            on_tick(ticks, root)
        if status == Status.SUCCESS:
            break
        robot.step(steps)
    tip = root.tip()
    return status, ticks, tip.name if tip is not None else ""


def run_trial(skill: Skill, task: str, seed: int, reverse: bool = False,
              perturb: Callable | None = None, render: str | None = None,
              engine: str = "py_trees", groot_port: int | None = None) -> TrialResult:
    """A fresh scene with objects placed at random (seeded), the skill executed, the outcome judged
    from the physics by the task's success check. ``render``: a .mp4/.png file to draw the trial in;
    ``engine``: "py_trees" or "btcpp" (:func:`execute`)."""
    recorder = None
    if render is not None:
        from .render import TrialRecorder  # sets MUJOCO_GL before mujoco loads
    from .sim.robot import SimRobot
    from .sim.tasks import sample_placements, success

    rng = np.random.default_rng(seed)
    placements = sample_placements(task, rng, reverse=reverse)
    robot = SimRobot(task=task, placements=placements, seed=seed)
    if render is not None:
        recorder = TrialRecorder(robot, render)
    wall = time.perf_counter()

    slip = SlipWatch(skill)

    def hook(ticks, root):
        slip(robot)
        if perturb is not None:
            perturb(robot, root, ticks)
        if recorder is not None:
            recorder(ticks, root)

    try:
        status, ticks, tip = execute(robot, skill, on_tick=hook, engine=engine,
                                     groot_port=groot_port)
    except SimulationError as exc:
        kind = JOINT_LIMIT if "joint limits" in str(exc) else SIMULATION
        return TrialResult(seed, reverse, False, f"{kind}: {exc}", round(robot.time, 3),
                           round(time.perf_counter() - wall, 3), 0, kind)
    robot.command(None, None)
    for _ in range(int(SETTLE_S / DMP_DT)):
        robot.step(int(round(DMP_DT / robot.dt)))
        if recorder is not None:
            recorder()
    if recorder is not None:
        recorder.save()
    ok, why = success(robot, task)
    failure = ""
    if status != Status.SUCCESS:
        ok, failure = False, TIMEOUT
        why = f"timeout: the tree was still running '{tip}' after {robot.time:.1f} s ({why})"
    elif not ok:
        failure = WRONG_FINAL_STATE
        why = f"wrong final state: {why}"
    if not ok and slip.slipped_at is not None:
        failure = SLIPPED
        why = f"object slipped: {skill.target} left the closed gripper at t={slip.slipped_at:.1f} s ({why})"
    return TrialResult(seed, reverse, bool(ok), why, round(robot.time, 3),
                       round(time.perf_counter() - wall, 3), ticks, failure)


class SlipWatch:
    """Notices the target leaving a closed gripper: held (gripper closed, TCP within the grounding
    threshold of the target), then, with the gripper still closed, the TCP beyond twice that."""

    def __init__(self, skill: Skill):
        self.target = skill.target
        self.near = skill.grounder.threshold
        self.closed_above = skill.grounder.gripper_threshold
        self.held = False
        self.slipped_at: float | None = None

    def __call__(self, robot) -> None:
        closed = robot.gripper() > self.closed_above
        d = float(np.linalg.norm(robot.ee_pose().position - robot.object_pose(self.target).position))
        if not closed:
            self.held = False
        elif d <= self.near:
            self.held = True
        elif self.held and d > 2 * self.near and self.slipped_at is None:
            self.slipped_at = robot.time
            self.held = False
