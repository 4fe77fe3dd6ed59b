"""The behaviour tree (design §6), built by one function from the learned conditions.

Atomic tree of action a::

    Fallback( Parallel[SuccessOnAll]( eff(a) checks…, "action a completed" ),
              Sequence( <atomic tree of action a−1>, Action a ) )

The chain nests the K atomic trees; the root is action K's. Every tick re-checks the effects against
the live world, so when an object is moved the first unmet effect is re-achieved. The same structure
is rendered as text, exported to BehaviorTree.CPP v4 XML and drawn — the picture is the tree that runs.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np
import py_trees
from py_trees.common import ParallelPolicy, Status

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


def satisfies(state: GroundedState, variable: str, value: str) -> bool:
    """Whether ``state`` meets the condition ``variable=value``; ``o=on_goal`` entails ``o=near``."""
    have = state.value(variable)
    if variable == "o" and value == "near":
        return have in ("near", "on_goal")
    return have == value


class Condition(py_trees.behaviour.Behaviour):
    """Checks ``variable=value`` of a skill's grounded state against the live world each tick."""

    def __init__(self, skill: str, variable: str, value: str, world: World | None):
        super().__init__(name=f"{variable}={value}?")
        self.skill, self.variable, self.value, self.world = skill, variable, value, world

    def update(self) -> Status:
        if self.world is None:
            return Status.FAILURE
        ok = satisfies(self.world.state(self.skill), self.variable, self.value)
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

    def __init__(self, skill: str, action: LearnedAction, world: World | None, memory: TreeMemory):
        super().__init__(name=f"Action {action.index} {action.label}")
        self.skill, self.action, self.world, self.memory = skill, action, world, memory
        self.runner: PrimitiveRunner | None = None
        self._last_gripper = 0.0
        self._overtime = 0.0

    def _goal(self) -> Pose:
        p = self.action.primitive
        return self.world.object_pose(p.relative_object).compose(p.goal_offset)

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


def atomic_tree(skill: str, action: LearnedAction, previous: py_trees.behaviour.Behaviour | None,
                world: World | None, memory: TreeMemory) -> py_trees.behaviour.Behaviour:
    """The atomic tree of one action, wrapping the tree of the actions before it."""
    checks = [Condition(skill, v, x, world) for v, x in sorted(action.eff.items())]
    checks.append(Completed(skill, action.index, memory))
    done = py_trees.composites.Parallel(
        name=f"effects of {action.index} hold", policy=ParallelPolicy.SuccessOnAll(), children=checks
    )
    act = Action(skill, action, world, memory)
    run = py_trees.composites.Sequence(
        name=f"achieve {action.index}", memory=False,
        children=[previous, act] if previous is not None else [act],
    )
    return py_trees.composites.Selector(
        name=f"{action.index} {action.label}", memory=False, children=[done, run]
    )


def build_tree(skill: Skill, world: World | None = None,
               memory: TreeMemory | None = None) -> py_trees.behaviour.Behaviour:
    """The chained tree of a skill, or its stored tree (``Skill.tree``, an imported one) when it
    has one; ``world=None`` builds the structure only (for show/export)."""
    memory = memory if memory is not None else TreeMemory()
    if skill.tree is not None:
        return build_stored(skill, skill.tree, world, memory)
    root = None
    for action in skill.actions:
        root = atomic_tree(skill.name, action, root, world, memory)
    return root


def build_stored(skill: Skill, spec: TreeSpec, world: World | None,
                 memory: TreeMemory) -> py_trees.behaviour.Behaviour:
    """The tree a stored structure describes, with the same leaves as the chained tree."""
    if spec.kind == "condition":
        node = Condition(skill.name, spec.variable, spec.value, world)
    elif spec.kind == "completed":
        node = Completed(skill.name, spec.action, memory)
    elif spec.kind == "action":
        node = Action(skill.name, {a.index: a for a in skill.actions}[spec.action], world, memory)
    else:
        children = [build_stored(skill, c, world, memory) for c in spec.children]
        if spec.kind == "fallback":
            node = py_trees.composites.Selector(name="fallback", memory=False, children=children)
        elif spec.kind == "sequence":
            node = py_trees.composites.Sequence(name="sequence", memory=False, children=children)
        else:
            node = py_trees.composites.Parallel(name="parallel", policy=ParallelPolicy.SuccessOnAll(),
                                                children=children)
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
