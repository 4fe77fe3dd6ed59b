"""The behaviour tree (design §6), built by one function from the learned conditions.

Atomic tree of action a::

    Fallback( Parallel[SuccessOnAll]( eff(a) checks…, "action a completed" ),
              Sequence( <atomic tree of action a−1>, Action a ) )

The chain nests the K atomic trees; the root is action K's. Every tick re-checks the effects against
the live world, so when an object is moved the first unmet effect is re-achieved. The same structure
is rendered as text, exported to BehaviorTree.CPP v4 XML and drawn — the picture is the tree that runs.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import py_trees
from py_trees.common import ParallelPolicy, Status

from .errors import ExecutionError
from .geometry import Pose
from .grounding import GroundedState
from .primitives import DMP_DT, PrimitiveRunner
from .skill import LearnedAction, Skill, TreeSpec

GOAL_TOLERANCE_M = 0.01
SETTLE_TIMEOUT_S = 1.5
GRIPPER_SETTLED = 0.002  # change of closedness per tick below which the fingers have stopped


class World(Protocol):
    """What the tree's leaves see of a robot: the grounded state, poses and commands."""

    def state(self, skill: str) -> GroundedState: ...
    def ee_pose(self) -> Pose: ...
    def object_pose(self, name: str) -> Pose: ...
    def gripper(self) -> float: ...
    def command(self, pose: Pose | None, gripper: float | None) -> None: ...


@dataclass
class TreeMemory:
    """Which actions have completed since they were last started, per skill."""

    completed: dict[tuple[str, int], bool] = field(default_factory=dict)


class Condition(py_trees.behaviour.Behaviour):
    """Checks ``variable=value`` of a skill's grounded state against the live world each tick;
    ``accepted`` the values under which it holds (the logic's ``entails/3``:
    :meth:`cobt.skill.Skill.accepted_values`)."""

    def __init__(
        self, skill: str, variable: str, value: str, accepted: frozenset[str] | None = None
    ):
        super().__init__(name=f"{variable}={value}?")
        self.skill, self.variable, self.value = skill, variable, value
        self.accepted = frozenset({value}) if accepted is None else accepted
        self.world: World | None = None

    def setup(self, **kwargs) -> None:
        """Connect to the robot's view: ``world=`` (see :func:`connect`)."""
        self.world = kwargs.get("world")

    def update(self) -> Status:
        if self.world is None:
            return Status.FAILURE
        ok = self.world.state(self.skill).value(self.variable) in self.accepted
        return Status.SUCCESS if ok else Status.FAILURE


class Completed(py_trees.behaviour.Behaviour):
    """Succeeds once action ``index`` of ``skill`` has run to its end since it was last started."""

    def __init__(self, skill: str, index: int, memory: TreeMemory):
        super().__init__(name=f"action {index} completed?")
        self.key, self.memory = (skill, index), memory

    def update(self) -> Status:
        return Status.SUCCESS if self.memory.completed.get(self.key) else Status.FAILURE


class Action(py_trees.behaviour.Behaviour):
    """Runs an action's primitive: one DMP step per tick towards (relative object) ∘ T, the goal
    following the object while it moves; succeeds when the motion has ended, the end effector is at
    its goal and the fingers have settled."""

    def __init__(self, skill: str, action: LearnedAction, memory: TreeMemory):
        super().__init__(name=f"Action {action.index} {action.label}")
        self.skill, self.action, self.memory = skill, action, memory
        self.world: World | None = None
        self.runner: PrimitiveRunner | None = None
        self._last_gripper = 0.0
        self._overtime = 0.0

    def setup(self, **kwargs) -> None:
        """Connect to the robot's view: ``world=`` (see :func:`connect`)."""
        self.world = kwargs.get("world")

    def _goal(self) -> Pose:
        if self.world is None:
            raise ExecutionError(f"{self.name}: not connected to a robot (tree.connect)")
        p = self.action.primitive
        return self.world.object_pose(p.relative_object).upright().compose(p.goal_offset)

    def initialise(self) -> None:
        self.memory.completed[(self.skill, self.action.index)] = False
        if self.world is None:
            return
        self.runner = PrimitiveRunner(self.action.primitive, self.world.ee_pose(), self._goal())
        self._last_gripper = self.world.gripper()
        self._overtime = 0.0

    def update(self) -> Status:
        if self.world is None or self.runner is None:
            return Status.FAILURE
        goal = self._goal()
        self.runner.set_goal(goal)
        was_finished = self.runner.finished
        target = self.runner.step()
        grip = self.action.primitive.gripper_at(self.runner.fraction)
        if was_finished:
            # The DMP has converged in time; hold the live goal so a late object move is followed.
            target = goal
            self._overtime += DMP_DT
        self.world.command(target, grip)
        if not was_finished:
            return Status.RUNNING
        gripper = self.world.gripper()
        settled = abs(gripper - self._last_gripper) < GRIPPER_SETTLED
        self._last_gripper = gripper
        at_goal = np.linalg.norm(self.world.ee_pose().position - goal.position) < GOAL_TOLERANCE_M
        if (at_goal and settled) or self._overtime > SETTLE_TIMEOUT_S:
            self.memory.completed[(self.skill, self.action.index)] = True
            return Status.SUCCESS
        return Status.RUNNING

    def terminate(self, new_status: Status) -> None:
        if new_status == Status.INVALID:
            self.runner = None


def atomic_tree(
    skill: Skill,
    action: LearnedAction,
    previous: py_trees.behaviour.Behaviour | None,
    memory: TreeMemory,
) -> py_trees.behaviour.Behaviour:
    """The atomic tree of one action, wrapping the tree of the actions before it."""
    checks: list[py_trees.behaviour.Behaviour] = [
        Condition(skill.name, v, x, skill.accepted_values(v, x))
        for v, x in sorted(action.eff.items())
    ]
    checks.append(Completed(skill.name, action.index, memory))
    done = py_trees.composites.Parallel(
        name=f"effects of {action.index} hold",
        policy=ParallelPolicy.SuccessOnAll(),
        children=checks,
    )
    act = Action(skill.name, action, memory)
    run = py_trees.composites.Sequence(
        name=f"achieve {action.index}",
        memory=False,
        children=[previous, act] if previous is not None else [act],
    )
    return py_trees.composites.Selector(
        name=f"{action.index} {action.label}", memory=False, children=[done, run]
    )


def build_tree(skill: Skill, memory: TreeMemory | None = None) -> py_trees.behaviour.Behaviour:
    """The chained tree of a skill, or its stored tree (``Skill.tree``, an imported one) when it
    has one: the structure that is shown, exported, drawn and — connected to a robot's view with
    :func:`connect` — run."""
    memory = memory if memory is not None else TreeMemory()
    if skill.tree is not None:
        return build_stored(skill, skill.tree, memory)
    root = None
    for action in skill.actions:
        root = atomic_tree(skill, action, root, memory)
    if root is None:
        raise ExecutionError(f"skill {skill.name!r} has no actions")
    return root


def connect(root: py_trees.behaviour.Behaviour, world: World) -> py_trees.behaviour.Behaviour:
    """The py_trees lifecycle's ``setup``: every leaf of ``root`` connected to ``world``, the
    robot's view it checks and commands; returns ``root``."""
    py_trees.trees.setup(root, world=world)
    return root


# --- composites (design §9) --------------------------------------------------------------------
#
#     Sequence( for each skill S, in the composition's order:
#               Fallback( Parallel[SuccessOnAll]( S's task goal?, "S completed?" ),
#                         Sequence( "start S", <chained tree of S>, "S completed" ) ) )
#
# Each skill's subtree is its own chained tree, unchanged. It is guarded by the skill's task goal
# and its completion only, not by the effects of its last action: placing piece 2 next to piece 1
# brings the end effector near piece 1 (piece 1's e=not_near breaks), and that must not re-run
# piece 1's retreat. A skill whose target is moved off its goal fails its guard and runs again from
# where its chain says; "start S" forgets S's completion, so a re-run counts only once it has ended
# again. The root sequence re-checks every guard at every tick and runs one action at a time. A
# single skill is a one-part composite that needs no guard: its tree is its chained tree.


@dataclass
class CompositeMemory(TreeMemory):
    """:class:`~cobt.tree.TreeMemory` plus which skills of the composite have completed since
    they were last started."""

    finished: dict[str, bool] = field(default_factory=dict)


class SkillCompleted(py_trees.behaviour.Behaviour):
    """Succeeds once the chained tree of ``skill`` has ended since it was last started."""

    def __init__(self, skill: str, memory: CompositeMemory):
        super().__init__(name=f"{skill} completed?")
        self.skill, self.memory = skill, memory

    def update(self) -> Status:
        return Status.SUCCESS if self.memory.finished.get(self.skill) else Status.FAILURE


class MarkSkill(py_trees.behaviour.Behaviour):
    """Records whether ``skill`` has completed: ``completed`` False where its chained tree starts
    (it is being run, again), True where that tree has ended."""

    def __init__(self, skill: str, memory: CompositeMemory, completed: bool):
        super().__init__(name=f"{skill} completed" if completed else f"start {skill}")
        self.skill, self.memory, self.completed = skill, memory, completed

    def update(self) -> Status:
        self.memory.finished[self.skill] = self.completed
        return Status.SUCCESS


def skill_subtree(
    position: int, skill: Skill, memory: CompositeMemory
) -> py_trees.behaviour.Behaviour:
    """One skill of a composite: skipped while its target is on its goal and it has completed,
    else its chained tree runs."""
    variable, value = skill.task_goal
    goal = Condition(skill.name, variable, value, skill.accepted_values(variable, value))
    done = py_trees.composites.Parallel(
        name=f"{skill.name} done",
        policy=ParallelPolicy.SuccessOnAll(),
        children=[goal, SkillCompleted(skill.name, memory)],
    )
    run = py_trees.composites.Sequence(
        name=f"run {skill.name}",
        memory=False,
        children=[
            MarkSkill(skill.name, memory, completed=False),
            build_tree(skill, memory),
            MarkSkill(skill.name, memory, completed=True),
        ],
    )
    return py_trees.composites.Selector(
        name=f"{position}. {skill.name}: {skill.target} -> {skill.goal}",
        memory=False,
        children=[done, run],
    )


def build_composite_tree(
    name: str, skills: Sequence[Skill], memory: CompositeMemory | None = None
) -> py_trees.behaviour.Behaviour:
    """The composite tree of goal-adapted ``skills`` in execution order (connect it to a robot's
    view with :func:`connect` to run it)."""
    if not skills:
        raise ExecutionError(f"composite {name!r} has no skills")
    memory = memory if memory is not None else CompositeMemory()
    return py_trees.composites.Sequence(
        name=f"composite {name}",
        memory=False,
        children=[skill_subtree(i, s, memory) for i, s in enumerate(skills, start=1)],
    )


def build_stored(skill: Skill, spec: TreeSpec, memory: TreeMemory) -> py_trees.behaviour.Behaviour:
    """The tree a stored structure describes, with the same leaves as the chained tree."""
    if spec.kind == "condition":
        node: py_trees.behaviour.Behaviour = Condition(
            skill.name, spec.variable, spec.value, skill.accepted_values(spec.variable, spec.value)
        )
    elif spec.kind == "completed":
        node = Completed(skill.name, spec.action, memory)
    elif spec.kind == "action":
        node = Action(skill.name, {a.index: a for a in skill.actions}[spec.action], memory)
    else:
        children = [build_stored(skill, c, memory) for c in spec.children]
        if spec.kind == "fallback":
            node = py_trees.composites.Selector(name="fallback", memory=False, children=children)
        elif spec.kind == "sequence":
            node = py_trees.composites.Sequence(name="sequence", memory=False, children=children)
        else:
            node = py_trees.composites.Parallel(
                name="parallel", policy=ParallelPolicy.SuccessOnAll(), children=children
            )
    if spec.name:
        node.name = spec.name
    return node


def render_text(root: py_trees.behaviour.Behaviour) -> str:
    return py_trees.display.unicode_tree(root)


def to_btcpp_xml(root: py_trees.behaviour.Behaviour, tree_id: str) -> str:
    """BehaviorTree.CPP v4 XML of the tree, which Groot2 opens and BT.CPP loads
    (:func:`cobt.btcpp.to_xml`)."""
    from .btcpp import to_xml

    return to_xml(root, tree_id)
