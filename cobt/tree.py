"""The behaviour tree (design §6), built by one function from the learned conditions.

Atomic tree of action a::

    Fallback( Parallel[SuccessOnAll]( eff(a) checks…, "action a completed" ),
              Sequence( <atomic tree of action a−1>, Action a ) )

The chain nests the K atomic trees; the root is action K's. Every tick re-checks the effects against
the live world, so when an object is moved the first unmet effect is re-achieved. The same structure
is rendered as text, exported to BehaviorTree.CPP v4 XML and drawn — the picture is the tree that runs.
"""

from __future__ import annotations

import collections.abc
from dataclasses import dataclass, field
from typing import Protocol

import py_trees
from py_trees.common import ParallelPolicy, Status

from .errors import ExecutionError
from .geometry import Pose, length
from .grounding import GroundedState
from .primitives import DMP_DT, PrimitiveRunner, cartesian_dmp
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


# --- ticking -------------------------------------------------------------------------------------
#
# The tree ticks at 100 Hz inside a 2 ms control cycle (design §12). py_trees' own tick() is a
# generator that formats a debug string in every tick() and stop() of every node, whether debug
# logging is on or not; through a 15-action composite that machinery cost more than the
# conditions and the primitive step together. Every node here therefore has a tick_once() that
# runs the py_trees algorithm of its class (the same statuses, the same initialise/update/
# terminate calls in the same order, the same current_child and so the same tip()) as plain
# calls, and a stop() without the debug string. tick() is py_trees' generator, unchanged, for
# py_trees' BehaviourTree and its visitors; both give the same tree.

_RUNNING, _SUCCESS = Status.RUNNING, Status.SUCCESS
_FAILURE, _INVALID = Status.FAILURE, Status.INVALID


class Leaf(py_trees.behaviour.Behaviour):
    """A py_trees behaviour whose :meth:`tick_once` and :meth:`stop` are py_trees' without the
    generator and the debug strings (see the note above)."""

    def tick_once(self) -> None:
        if self.status != _RUNNING:
            self.initialise()
        new_status = self.update()
        if new_status.__class__ is not Status:
            self.logger.error(
                f"A behaviour returned an invalid status, setting to INVALID [{new_status}][{self.name}]"
            )
            new_status = _INVALID
        if new_status != _RUNNING:
            self.stop(new_status)
        self.status = new_status

    def stop(self, new_status: Status) -> None:
        # py_trees also renews self.iterator here, a generator nothing reads
        self.terminate(new_status)
        self.status = new_status


def _stop_composite(node: py_trees.composites.Composite, new_status: Status) -> None:
    """py_trees' Composite.stop, which our composites' stop() reaches without a debug string."""
    if new_status == _INVALID:
        node.current_child = None
        for child in node.children:
            if child.status != _INVALID:
                child.stop(new_status)
    node.terminate(new_status)
    node.status = new_status


class Selector(py_trees.composites.Selector):
    """py_trees' Selector (the fallback), ticked by :meth:`tick_once` without generators."""

    def tick_once(self) -> None:
        children = self.children
        if self.status != _RUNNING:
            self.current_child = children[0] if children else None
            self.initialise()
        if not children:
            self.current_child = None
            self.stop(_FAILURE)
            return
        index = 0
        if self.memory:
            assert self.current_child is not None  # set above (as py_trees asserts)
            index = children.index(self.current_child)
            for child in children[:index]:
                if child.status != _INVALID:
                    child.stop(_INVALID)
        previous = self.current_child
        for child in children[index:] if index else children:
            child.tick_once()
            status = child.status
            if status == _RUNNING or status == _SUCCESS:
                self.current_child = child
                if previous is None or previous != child:
                    # interrupted: invalidate everything of a lower priority
                    passed = False
                    for other in children:
                        if passed and other.status != _INVALID:
                            other.stop(_INVALID)
                        passed = True if other == child else passed
                if status == _SUCCESS:
                    self.stop(status)
                else:
                    self.status = status
                return
        self.stop(_FAILURE)
        self.current_child = children[-1]

    def stop(self, new_status: Status = _INVALID) -> None:
        _stop_composite(self, new_status)


class Sequence(py_trees.composites.Sequence):
    """py_trees' Sequence, ticked by :meth:`tick_once` without generators."""

    def tick_once(self) -> None:
        children = self.children
        index = 0
        if self.status != _RUNNING:
            self.current_child = children[0] if children else None
            for child in children:
                if child.status != _INVALID:
                    child.stop(_INVALID)
            self.initialise()
        elif self.memory and self.current_child is not None:
            index = children.index(self.current_child)
        else:
            self.current_child = children[0] if children else None
        if not children:
            self.current_child = None
            self.stop(_SUCCESS)
            return
        last = len(children) - 1
        for child in children[index:] if index else children:
            child.tick_once()
            status = child.status
            if status != _SUCCESS:
                if not self.memory:
                    # kill dangling runners
                    for other in children[index + 1 :]:
                        if other.status != _INVALID:
                            other.stop(_INVALID)
                if status != _RUNNING:
                    self.stop(status)
                else:
                    self.status = status
                return
            if index < last:
                index += 1
                self.current_child = children[index]
        self.stop(_SUCCESS)

    def stop(self, new_status: Status = _INVALID) -> None:
        _stop_composite(self, new_status)


class Parallel(py_trees.composites.Parallel):
    """py_trees' Parallel, ticked by :meth:`tick_once` without generators."""

    def tick_once(self) -> None:
        policy = self.policy
        if isinstance(policy, ParallelPolicy.SuccessOnSelected):  # the only one it validates
            self.validate_policy_configuration()
        children = self.children
        if self.status != _RUNNING:
            for child in children:
                if child.status != _INVALID:
                    child.stop(_INVALID)
            self.current_child = None
            self.initialise()
        if not children:
            self.current_child = None
            self.stop(_SUCCESS)
            return
        synchronise = self.policy.synchronise
        for child in children:
            if synchronise and child.status == _SUCCESS:
                continue
            child.tick_once()
        new_status = _RUNNING
        self.current_child = children[-1]
        failed = next((c for c in children if c.status == _FAILURE), None)
        if failed is not None:
            self.current_child = failed
            new_status = _FAILURE
        elif isinstance(policy, ParallelPolicy.SuccessOnAll):
            if all(c.status == _SUCCESS for c in children):
                new_status = _SUCCESS
                self.current_child = children[-1]
        elif isinstance(policy, ParallelPolicy.SuccessOnOne):
            for child in reversed(children):
                if child.status == _SUCCESS:
                    new_status = _SUCCESS
                    self.current_child = child
                    break
        elif isinstance(policy, ParallelPolicy.SuccessOnSelected):
            if all(c.status == _SUCCESS for c in policy.children):
                new_status = _SUCCESS
                self.current_child = policy.children[-1]
        else:
            raise RuntimeError(
                f"this parallel has been configured with an unrecognised policy [{type(policy)}]"
            )
        if new_status != _RUNNING:
            self.stop(new_status)
        self.status = new_status

    def stop(self, new_status: Status = _INVALID) -> None:
        for child in self.children:
            if child.status == _RUNNING:
                child.stop(_INVALID)
        _stop_composite(self, new_status)


class Condition(Leaf):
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


class Completed(Leaf):
    """Succeeds once action ``index`` of ``skill`` has run to its end since it was last started."""

    def __init__(self, skill: str, index: int, memory: TreeMemory):
        super().__init__(name=f"action {index} completed?")
        self.key, self.memory = (skill, index), memory

    def update(self) -> Status:
        return Status.SUCCESS if self.memory.completed.get(self.key) else Status.FAILURE


class Action(Leaf):
    """Runs an action's primitive: one DMP step per tick towards (relative object) ∘ T, the goal
    following the object while it moves; succeeds when the motion has ended, the end effector is at
    its goal and the fingers have settled. A release holds its goal where its object was when it
    began: the piece it sets down rests on that object, and a goal that followed it would feed the
    hand's push back to the hand (a cube released into a drawer pushed it shut). A grasp follows.
    """

    def __init__(self, skill: str, action: LearnedAction, memory: TreeMemory):
        super().__init__(name=f"Action {action.index} {action.label}")
        self.skill, self.action, self.memory = skill, action, memory
        self.world: World | None = None
        self.runner: PrimitiveRunner | None = None
        self._last_gripper, self._overtime = 0.0, 0.0
        self._held: Pose | None = None  # a release's goal, fixed when it began

    def setup(self, **kwargs) -> None:
        """Connect to the robot's view: ``world=`` (see :func:`connect`)."""
        self.world = kwargs.get("world")

    def _goal(self) -> Pose:
        if self.world is None:
            raise ExecutionError(f"{self.name}: not connected to a robot (tree.connect)")
        if self._held is not None:
            return self._held
        p = self.action.primitive
        return self.world.object_pose(p.relative_object).upright().compose(p.goal_offset)

    def initialise(self) -> None:
        self.memory.completed[(self.skill, self.action.index)] = False
        self._held = None
        if self.world is None:
            return
        self._held = self._goal() if self.action.label == "release" else None
        self.runner = PrimitiveRunner(self.action.primitive, self.world.ee_pose(), self._goal())
        self._last_gripper, self._overtime = self.world.gripper(), 0.0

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
        at_goal = length(self.world.ee_pose().position - goal.position) < GOAL_TOLERANCE_M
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
    done = Parallel(
        name=f"effects of {action.index} hold",
        policy=ParallelPolicy.SuccessOnAll(),
        children=checks,
    )
    act = Action(skill.name, action, memory)
    run = Sequence(
        name=f"achieve {action.index}",
        memory=False,
        children=[previous, act] if previous is not None else [act],
    )
    return Selector(name=f"{action.index} {action.label}", memory=False, children=[done, run])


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
    robot's view it checks and commands; returns ``root``. The primitives' library is loaded
    here, not in the tick that starts the first action."""
    cartesian_dmp()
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


class SkillCompleted(Leaf):
    """Succeeds once the chained tree of ``skill`` has ended since it was last started."""

    def __init__(self, skill: str, memory: CompositeMemory):
        super().__init__(name=f"{skill} completed?")
        self.skill, self.memory = skill, memory

    def update(self) -> Status:
        return Status.SUCCESS if self.memory.finished.get(self.skill) else Status.FAILURE


class MarkSkill(Leaf):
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
    done = Parallel(
        name=f"{skill.name} done",
        policy=ParallelPolicy.SuccessOnAll(),
        children=[goal, SkillCompleted(skill.name, memory)],
    )
    run = Sequence(
        name=f"run {skill.name}",
        memory=False,
        children=[
            MarkSkill(skill.name, memory, completed=False),
            build_tree(skill, memory),
            MarkSkill(skill.name, memory, completed=True),
        ],
    )
    return Selector(
        name=f"{position}. {skill.name}: {skill.target} -> {skill.goal}",
        memory=False,
        children=[done, run],
    )


def build_composite_tree(
    name: str, skills: collections.abc.Sequence[Skill], memory: CompositeMemory | None = None
) -> py_trees.behaviour.Behaviour:
    """The composite tree of goal-adapted ``skills`` in execution order (connect it to a robot's
    view with :func:`connect` to run it)."""
    if not skills:
        raise ExecutionError(f"composite {name!r} has no skills")
    memory = memory if memory is not None else CompositeMemory()
    return Sequence(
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
            node = Selector(name="fallback", memory=False, children=children)
        elif spec.kind == "sequence":
            node = Sequence(name="sequence", memory=False, children=children)
        else:
            node = Parallel(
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
