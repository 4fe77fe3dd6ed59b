"""The executor: ticks a behaviour tree against a robot (:class:`cobt.robot.Robot`).

The tree ticks at 100 Hz (each tick advances the DMP of the running action one step and re-checks
every condition on the way there); the robot's servo runs at 500 Hz between ticks, like UR's RTDE.
A single skill runs its chained tree; a composite (design §9) runs the composite tree of its
goal-adapted skills. Judging a trial is the simulator's business (:mod:`cobt.sim.trial`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any, cast

import numpy as np
import py_trees
from py_trees.common import Status

from .errors import ExecutionError
from .geometry import Pose, length
from .grounding import GroundedState
from .primitives import DMP_DT
from .robot import Robot
from .skill import Skill
from .symmetry import SymmetricFrames
from .tree import (
    GOAL_TOLERANCE_M,
    CompositeMemory,
    TreeMemory,
    build_composite_tree,
    build_tree,
    connect,
)

OnTick = Callable[[int, py_trees.behaviour.Behaviour], None]


class RobotWorld:
    """The tree's view of a :class:`~cobt.robot.Robot`: the grounded state of each skill computed
    from what the robot observes, once per tick; an object the cell declares symmetric is seen in
    the equivalent frame the arm can follow (:mod:`cobt.symmetry`)."""

    def __init__(self, robot: Robot, skills: Sequence[Skill]):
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
        self._near_start: dict[str, float] = {}
        for s in skills:
            tgt = robot.object_pose(s.target).position
            goal = s.grounder.goal_position(robot.object_pose(s.goal))
            self._start_distance[s.name] = float(np.linalg.norm(tgt - goal))
            if (near := _demonstrated_near(s)) is not None:
                self._near_start[s.name] = near + GOAL_TOLERANCE_M + s.grounder.threshold
        self._near: set[str] = set()  # skills whose held target has come near its goal
        self.frames = SymmetricFrames(robot, skills)
        # The snapshot of the robot's current instant (robot.time): every leaf of a tick reads
        # the same poses and grounded states, each measured or grounded once.
        self._time = -1.0
        self._states: dict[str, GroundedState] = {}
        self._poses: dict[str, Pose] = {}
        self._ee: Pose | None = None
        self._gripper: float | None = None

    def _now(self) -> None:
        """Forget the snapshot when the robot's time has moved on."""
        t = self.robot.time
        if t != self._time:
            self._time = t
            self._states.clear()
            self._poses.clear()
            self._ee = self._gripper = None

    def state(self, skill: str) -> GroundedState:
        self._now()
        st = self._states.get(skill)
        if st is None:
            s = self.skills[skill]
            gr = s.grounder
            g, ee = gr.gripper_value(self.gripper()), self.ee_pose().position
            target = self.object_pose(s.target).position
            goal = gr.goal_position(self.object_pose(s.goal))
            # e as ground_at decides it (it does not depend on the start distance), so that the
            # state is grounded once
            held = g == "close" and length(ee - target) <= gr.threshold
            if not held:
                # On a live robot, design §4's "start" is where the target was last picked up:
                # while it is not held its start distance follows it, so a target that someone
                # moves (or that is put down) nearer its goal is not "near" it.
                self._start_distance[skill] = length(target - goal)
            # Once a held target has come near its goal it stays near until it is back as far as
            # where it was picked up: a target picked up close to its goal (its start distance
            # little more than the threshold plus its distance at the transport's end) would
            # otherwise flip between near and not at the next action's first motion, and the tree
            # would re-run the transport instead of going on (a pour whose cup was moved near its
            # set-down spot).
            band = gr.threshold if skill in self._near else 0.0
            # A target picked up less than the threshold farther from its goal than the
            # demonstration called near (a cup 14 cm from its set-down spot, the pour above the
            # bowl 10 cm from it: pouring, trial 10971015 at realistic) is near as close as the
            # demonstration's near, within the tree's goal tolerance: else the carry that ends
            # there would never make o=near and would run again and again.
            start = max(self._start_distance[skill], self._near_start.get(skill, 0.0))
            st = gr.ground_at(g, ee, target, goal, start + band)
            if held and st.o is not None:
                self._near.add(skill)
            else:
                self._near.discard(skill)
            self._states[skill] = st
        return st

    def ee_pose(self) -> Pose:
        self._now()
        if self._ee is None:
            self._ee = _frozen(self.robot.ee_pose())
        return self._ee

    def object_pose(self, name: str) -> Pose:
        self._now()
        pose = self._poses.get(name)
        if pose is None:
            seen = self.frames.view(name, self.robot.object_pose(name), self.object_pose)
            pose = self._poses[name] = _frozen(seen)
        return pose

    def gripper(self) -> float:
        self._now()
        if self._gripper is None:
            self._gripper = self.robot.gripper()
        return self._gripper

    def command(self, pose: Pose | None, gripper: float | None) -> None:
        self.robot.command(pose, gripper)


def _demonstrated_near(skill: Skill) -> float | None:
    """The farthest the target was from its goal position at a boundary where the demonstration
    grounded it ``o=near`` (m); None without one (or without measurements)."""
    m = skill.measurements
    if m is None:
        return None
    near = [d for st, d in zip(skill.states, m.target_goal, strict=False) if st.o == "near"]
    return max(near) if near else None


def _frozen(pose: Pose) -> Pose:
    """``pose`` with read-only arrays: a snapshot is shared by every leaf of a tick."""
    pose.position.flags.writeable = False
    pose.quaternion.flags.writeable = False
    return pose


def time_limit(skills: Sequence[Skill]) -> float:
    """Simulated seconds a tree may run: twice each skill's demonstration, plus 20 s each."""
    return sum(2.0 * (s.times[-1] - s.times[0]) + 20.0 for s in skills)


ENGINES = ("py_trees", "btcpp")


def execute(
    robot: Robot,
    skills: Sequence[Skill],
    composite: str | None = None,
    max_time_s: float | None = None,
    on_tick: OnTick | None = None,
    engine: str = "py_trees",
    groot_port: int | None = None,
) -> tuple[Status, int, str]:
    """Tick the tree of one skill (``composite`` None) or the composite tree named ``composite``
    of the goal-adapted ``skills`` until it succeeds or ``max_time_s`` (default
    :func:`time_limit`) of robot time pass, in py_trees or, with ``engine="btcpp"``, its exported
    XML in BehaviorTree.CPP (:func:`cobt.btcpp.run_in_btcpp`, publishing to Groot2 on
    ``groot_port`` if given). Returns the final status, the number of ticks and the name of the
    node running at the end."""
    if engine not in ENGINES:
        raise ExecutionError(f"engine {engine!r} is not one of {', '.join(ENGINES)}")
    if composite is None and len(skills) != 1:
        raise ExecutionError(f"one skill runs alone, {len(skills)} only as a composite")
    limit = max_time_s if max_time_s is not None else time_limit(skills)
    if engine == "btcpp":
        if composite is not None:
            raise ExecutionError(
                f"composite {composite!r}: --engine btcpp runs single skills; "
                "run composites with py_trees"
            )
        from .btcpp import run_in_btcpp  # BT.CPP's bindings load only when asked for

        # on_tick gets the BT.CPP tree, which answers tip() like a py_trees root does
        return run_in_btcpp(
            list(skills), robot, limit, on_tick=cast(Any, on_tick), groot_port=groot_port
        )
    world = RobotWorld(robot, skills)
    if composite is None:
        root = build_tree(skills[0], TreeMemory())
    else:
        root = build_composite_tree(composite, skills, CompositeMemory())
    connect(root, world)
    return run_tree(robot, root, limit, on_tick)


def run_tree(
    robot: Robot, root: py_trees.behaviour.Behaviour, limit_s: float, on_tick: OnTick | None = None
) -> tuple[Status, int, str]:
    """Tick a tree connected to ``robot``'s view every DMP_DT until it succeeds or ``limit_s`` of
    simulated time pass; the robot's servo steps between ticks. Returns what :func:`execute` does."""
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
