"""The learned tree executed against the MuJoCo robot (a synthetic demonstration: no recorder)."""

import pytest
from synthetic import pick_place

from cobt import pipeline
from cobt.errors import ExecutionError
from cobt.executor import RobotWorld as SimWorld
from cobt.sim.reactive import ReactiveHarness
from cobt.sim.trial import run_trial


@pytest.fixture(scope="module")
def skill():
    # The demonstrator's layout: cube on the left (+y), tray on the right.
    return pipeline.learn(pick_place(seed=0, cube=(0.45, 0.2), tray=(0.45, -0.2)), "cube_to_tray")


@pytest.mark.parametrize("seed,reverse", [(11, False), (12, True)])
def test_learned_tree_places_the_cube_in_the_tray_from_new_start_poses(skill, seed, reverse):
    r = run_trial(skill, "pick_place", seed, reverse=reverse)
    assert r.success, r.reason


def test_tree_reachieves_what_moving_the_objects_undid(skill):
    harness = ReactiveHarness(skill, "pick_place", seed=3)
    r = run_trial(skill, "pick_place", 3, perturb=harness)
    assert len(harness.log) == 3 and all("moved" in m for m in harness.log), harness.log
    assert r.success, r.reason


def test_a_skill_whose_objects_are_missing_is_refused(skill):
    import dataclasses

    from cobt.grounding import Roles
    from cobt.sim.robot import SimRobot

    mug = dataclasses.replace(skill.grounder, roles=Roles("mug", skill.goal))
    other = dataclasses.replace(skill, grounder=mug)
    with pytest.raises(ExecutionError, match="needs object.*mug.*scene has cube, tray"):
        SimWorld(SimRobot("pick_place"), [other])


class _Hand:
    """A stand-in robot for SlipWatch: a gripper closedness and TCP/target positions."""

    def __init__(self):
        import numpy as np

        from cobt.geometry import Pose

        self.pose, self.np = Pose, np
        self.time, self.closed, self.tcp, self.cube = 0.0, 0.0, np.zeros(3), np.zeros(3)

    def gripper(self):
        return self.closed

    def ee_pose(self):
        return self.pose.of(self.tcp)

    def object_pose(self, name):
        return self.pose.of(self.cube)


def test_slip_watch_tells_a_dropped_object_from_a_release(skill):
    from cobt.sim.trial import SlipWatch

    hand, watch = _Hand(), SlipWatch(skill)
    hand.closed = 1.0
    watch(hand)  # closed on the cube: held
    hand.time, hand.tcp = 1.0, hand.np.array([0.0, 0.0, 0.08])
    watch(hand)  # 8 cm: not yet beyond twice the threshold
    assert watch.slipped_at is None
    hand.time, hand.tcp = 2.0, hand.np.array([0.0, 0.0, 0.2])
    watch(hand)
    assert watch.slipped_at == 2.0

    released = SlipWatch(skill)
    hand.tcp, hand.closed = hand.np.zeros(3), 1.0
    released(hand)
    hand.closed = 0.0
    released(hand)  # opened: let go on purpose
    hand.closed, hand.tcp = 1.0, hand.np.array([0.0, 0.0, 0.2])
    released(hand)  # closing again far from the cube is not a slip
    assert released.slipped_at is None


class _Scene(_Hand):
    """A stand-in robot for SimWorld: a cube and a tray at fixed poses, the hand anywhere."""

    object_names = ("cube", "tray")

    def __init__(self, cube, tray):
        super().__init__()
        self.cube, self.tray = self.np.array(cube, float), self.pose.of(tray)

    def object_pose(self, name):
        return self.pose.of(self.cube) if name == "cube" else self.tray


def test_a_target_moved_nearer_its_goal_while_not_held_is_not_near(skill):
    """o=near means carried nearer the goal: the start distance is where the target was picked up."""
    scene = _Scene(cube=(0.45, 0.2, 0.02), tray=(0.45, -0.2, 0.01))
    scene.tcp = scene.np.array([0.4, 0.0, 0.27])
    world = SimWorld(scene, [skill])
    assert world.state(skill.name).o is None
    scene.time, scene.cube = 1.0, scene.np.array([0.45, 0.0, 0.02])  # 20 cm nearer, by someone else
    assert world.state(skill.name).o is None
    scene.time, scene.closed, scene.tcp = 2.0, 1.0, scene.cube.copy()  # picked up there
    assert world.state(skill.name).o is None
    scene.time, scene.cube = 3.0, scene.np.array([0.45, -0.1, 0.1])  # carried 10 cm nearer
    scene.tcp = scene.cube.copy()
    assert world.state(skill.name).o == "near"


class _Carried:
    """A stand-in robot whose hand holds the cube at a scripted distance from its place."""

    def __init__(self, skill):
        import numpy as np

        from cobt.geometry import Pose

        self.np, self.pose = np, Pose
        self.object_names = ("cube", "tray")
        self.tray = Pose.of([0.45, -0.2, 0.0])
        self.place = skill.grounder.goal_position(self.tray)
        self.time, self.closed, self.d = 0.0, 0.0, 0.30

    def _cube(self):
        return self.place + self.np.array([self.d, 0.0, 0.0])

    def object_pose(self, name):
        return self.tray if name == "tray" else self.pose.of(self._cube())

    def ee_pose(self):
        return self.pose.of(self._cube())

    def gripper(self):
        return self.closed


def test_a_held_target_that_came_near_its_goal_stays_near_until_back_where_it_was_picked_up(skill):
    # Picked up 30 cm from its place: near from 25 cm; once near it stays near up to 30 cm, so
    # the next action's first motion (a pour swinging the cup 1 cm back) does not re-run the
    # transport. Set down, the start distance follows the cube again.
    robot = _Carried(skill)
    world = SimWorld(robot, [skill])
    seen = []
    for t, (closed, d) in enumerate(
        [(0.0, 0.30), (1.0, 0.30), (1.0, 0.27), (1.0, 0.24), (1.0, 0.27), (1.0, 0.31), (1.0, 0.27)]
        + [(0.0, 0.27), (1.0, 0.27), (1.0, 0.24)]
    ):
        robot.time, robot.closed, robot.d = float(t), closed, d
        seen.append(world.state(skill.name).o)
    assert seen == [None, None, None, "near", "near", None, None, None, None, None], seen


def test_a_target_picked_up_close_to_its_goal_is_near_as_close_as_the_demonstrations_near(skill):
    # A demonstration whose carry ended 10 cm from the target's place, grounded o=near there
    # (a pour above the bowl beside the cup's set-down spot). Picked up 14 cm from its place,
    # the target is never 5 cm closer at the carry's end: near is then as close as the
    # demonstration's near within the goal tolerance (11 cm), and never where it was picked up.
    import dataclasses

    from cobt.grounding import GroundedState

    k = 2
    states = list(skill.states)
    states[k] = GroundedState(states[k].g, "near", states[k].e)
    distances = list(skill.measurements.target_goal)
    distances[k] = 0.10
    measurements = dataclasses.replace(skill.measurements, target_goal=tuple(distances))
    pour = dataclasses.replace(skill, states=tuple(states), measurements=measurements)
    robot = _Carried(pour)
    world = SimWorld(robot, [pour])
    seen = []
    for t, (closed, d) in enumerate([(0.0, 0.14), (1.0, 0.14), (1.0, 0.12), (1.0, 0.104)]):
        robot.time, robot.closed, robot.d = float(t), closed, d
        seen.append(world.state(pour.name).o)
    assert seen == [None, None, None, "near"], seen
    # picked up farther away, the rule of design §4 alone: near once 5 cm closer
    robot = _Carried(pour)
    far, seen = SimWorld(robot, [pour]), []
    for t, (closed, d) in enumerate([(0.0, 0.30), (1.0, 0.30), (1.0, 0.26), (1.0, 0.24)]):
        robot.time, robot.closed, robot.d = float(t), closed, d
        seen.append(far.state(pour.name).o)
    assert seen == [None, None, None, "near"], seen
