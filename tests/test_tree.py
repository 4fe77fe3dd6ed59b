import dataclasses

import numpy as np
import py_trees
import pytest
from py_trees.common import Status

from cobt.geometry import Pose
from cobt.grounding import GroundedState
from cobt.tree import (
    Action,
    Completed,
    Condition,
    TreeMemory,
    build_tree,
    connect,
    render_text,
    to_btcpp_xml,
)


def test_chain_nests_one_atomic_tree_per_action_with_the_last_at_the_root(synthetic_skill):
    root = build_tree(synthetic_skill)
    depth = 0
    node = root
    while node is not None:
        assert isinstance(node, py_trees.composites.Selector)
        done, run = node.children
        assert isinstance(done, py_trees.composites.Parallel)
        assert isinstance(done.children[-1], Completed)
        action = synthetic_skill.actions[-1 - depth]
        checks = {(c.variable, c.value) for c in done.children if isinstance(c, Condition)}
        assert checks == set(action.eff.items())
        assert (
            isinstance(run.children[-1], Action) and run.children[-1].action.index == action.index
        )
        node = run.children[0] if len(run.children) == 2 else None
        depth += 1
    assert depth == len(synthetic_skill.actions) == 5


def test_on_goal_satisfies_a_near_condition_as_the_logic_says(synthetic_skill):
    assert synthetic_skill.satisfies(GroundedState("close", "on_goal", "near"), "o", "near")
    assert not synthetic_skill.satisfies(GroundedState("close", "near", "near"), "o", "on_goal")
    assert ("o", "on_goal", "near") in synthetic_skill.entails


def test_text_and_xml_show_the_same_tree(synthetic_skill):
    root = build_tree(synthetic_skill)
    text = render_text(root)
    xml = to_btcpp_xml(root, "cube_to_tray")
    for a in synthetic_skill.actions:
        assert f"Action {a.index} {a.label}" in text
        assert f'name="Action {a.index} {a.label}"' in xml
    assert xml.count("<ReactiveFallback") == 5 and 'BTCPP_format="4"' in xml


class FakeWorld:
    """A symbolic world: each action, once run, sets its effects; conditions read them."""

    def __init__(self, state):
        self.s = state
        self.pose = Pose.of([0.4, 0.0, 0.2], [0, 1, 0, 0])

    def state(self, skill):
        return self.s

    def ee_pose(self):
        return self.pose

    def object_pose(self, name):
        return Pose.of([0.4, 0.0, 0.2], [1, 0, 0, 0])

    def gripper(self):
        return 0.0

    def command(self, pose, gripper):
        if pose is not None:
            self.pose = pose


def test_reactive_tree_reruns_the_first_action_whose_effect_breaks(synthetic_skill):
    world = FakeWorld(GroundedState(None, None, "not_near"))
    root = connect(build_tree(synthetic_skill), world)
    root.tick_once()
    assert root.tip().name.startswith("Action 1")
    # Suppose reach, grasp and transport are done: the cube is on the goal, held.
    world.s = GroundedState("close", "on_goal", "near")
    mem = _memory(root)
    for i in (1, 2, 3):
        mem.completed[("cube_to_tray", i)] = True
    root.tick_once()
    assert root.tip().name.startswith("Action 4")
    # Someone takes the cube out of the gripper and away: back to reaching.
    world.s = GroundedState("open", None, "not_near")
    root.tick_once()
    assert root.tip().name.startswith("Action 1")
    assert root.status == Status.RUNNING


def _memory(root):
    for node in root.iterate():
        if isinstance(node, Completed):
            return node.memory
    raise AssertionError("no Completed node")


class ScriptedWorld(FakeWorld):
    """A FakeWorld whose grounded state follows a script of (tick, state) changes, per skill."""

    def __init__(self, script):
        super().__init__(script[0][1])
        self.script, self.ticks = dict(script), 0

    def advance(self):
        self.ticks += 1
        self.s = self.script.get(self.ticks, self.s)


def _snapshot(root):
    tip = root.tip()
    return [(n.name, n.status) for n in root.iterate()], tip.name if tip is not None else None


def test_tick_once_runs_the_tree_exactly_as_py_trees_generator_tick_does(synthetic_skill):
    # The same scripted world drives two copies of a chained and of a composite tree: one ticked
    # by our tick_once, one by py_trees' own generator tick(); every node's status, the tip and
    # the commanded pose agree at every tick, through reactive breaks and re-runs.
    from cobt.tree import build_composite_tree

    script = [
        (0, GroundedState(None, None, "not_near")),
        (250, GroundedState(None, None, "near")),
        (500, GroundedState("close", None, "near")),
        (800, GroundedState("close", "on_goal", "near")),
        (900, GroundedState("open", None, "not_near")),  # someone takes the cube away
        (1000, GroundedState("close", "on_goal", "near")),
        (1300, GroundedState("open", "on_goal", "near")),
        (1600, GroundedState("open", "on_goal", "not_near")),
    ]
    skills = [dataclasses.replace(synthetic_skill, name=n) for n in ("first", "second")]
    makers = [lambda: build_tree(synthetic_skill), lambda: build_composite_tree("both", skills)]
    for make in makers:
        fast_world, slow_world = ScriptedWorld(script), ScriptedWorld(script)
        fast, slow = connect(make(), fast_world), connect(make(), slow_world)
        tips = set()
        for _ in range(2500):
            fast.tick_once()
            for _node in slow.tick():
                pass
            assert _snapshot(fast) == _snapshot(slow)
            assert np.array_equal(fast_world.pose.position, slow_world.pose.position)
            tips.add(_snapshot(fast)[1])
            fast_world.advance()
            slow_world.advance()
        assert {f"Action {a.index} {a.label}" for a in synthetic_skill.actions} <= tips
    fast.stop(Status.INVALID)
    slow.stop(Status.INVALID)
    assert _snapshot(fast) == _snapshot(slow)


class _SlidingWorld(FakeWorld):
    """A FakeWorld whose objects slide 1 mm along x each tick from the tick ``after`` on."""

    def __init__(self, after):
        super().__init__(GroundedState(None, None, "near"))
        self.ticks, self.after = 0, after

    def object_pose(self, name):
        shift = 0.001 * max(0, self.ticks - self.after)
        return Pose.of([0.4 + shift, 0.0, 0.2], [1, 0, 0, 0])


@pytest.mark.parametrize(
    "label,follows", [("release", False), ("grasp", True), ("transport", True)]
)
def test_a_release_holds_its_goal_where_the_object_was_when_it_began(
    synthetic_skill, label, follows
):
    # A release whose goal followed a drawer its own push slides would push it further (the
    # drawer-and-cube composite shut its drawer 2–3 cm that way); a grasp and a transport follow.
    action = next(a for a in synthetic_skill.actions if a.label == label)
    world = _SlidingWorld(after=5)
    node = Action(synthetic_skill.name, action, TreeMemory())
    node.setup(world=world)
    node.initialise()
    start_goal = node._goal().position.copy()
    for _ in range(40):
        world.ticks += 1
        node.update()
    moved = float(np.linalg.norm(node._goal().position - start_goal))
    assert (moved > 0.03) if follows else (moved < 1e-9), (label, moved)
