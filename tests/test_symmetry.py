"""Symmetric objects: the tree sees a square bowl from the side the arm can pour from."""

import numpy as np
import pytest

from cobt import pipeline
from cobt.demonstration import from_arrays
from cobt.executor import RobotWorld, execute
from cobt.geometry import Pose, quat_from_yaw, quat_multiply, upright_yaw
from cobt.robot import Symmetry
from cobt.sim import tasks
from cobt.sim.cell import LEVELS, TrackedRobot
from cobt.sim.recorder import record
from cobt.sim.robot import SimRobot
from cobt.symmetry import turned
from cobt.tree import GOAL_TOLERANCE_M

# The demonstration of evaluation seed 19839; its trial 19839504 had the harness move the bowl
# next to the robot's base, where the folded arm ran wrist 1 to its limit in the tracked frame.
SEED = 19839
BY_THE_BASE = {"cup": (0.47, 0.23, 0.09), "bowl": (0.26, -0.25, 0.506)}


@pytest.fixture(scope="module")
def skill():
    rec = record("pouring", seed=SEED)
    demo = from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source=f"record:{SEED}")
    return pipeline.learn(demo, "pour")


def test_turned_frames_share_the_symmetry_axis_and_come_round():
    symmetry = Symmetry(4, np.array([-0.06, 0.0, 0.0]))
    tracked = Pose(np.array([0.5, -0.2, 0.03]), quat_from_yaw(0.3))
    centre = tracked.position + np.array([-0.06 * np.cos(0.3), -0.06 * np.sin(0.3), 0.0])
    for turn in range(1, 4):
        frame = turned(tracked, symmetry, turn)
        assert upright_yaw(frame.quaternion) == pytest.approx(
            np.angle(np.exp(1j * (0.3 + turn * np.pi / 2)))
        )
        # the centre, -6 cm along the turned frame's x, is the same point
        x_axis = np.array([np.cos(0.3 + turn * np.pi / 2), np.sin(0.3 + turn * np.pi / 2), 0.0])
        assert np.allclose(frame.position - 0.06 * x_axis, centre)
    assert turned(tracked, symmetry, 4) is tracked
    four = turned(turned(tracked, symmetry, 2), symmetry, 2)
    assert np.allclose(four.position, tracked.position)


def test_a_tracker_frame_convention_does_not_move_the_symmetry_centre():
    """Declared in the tracker's frame: an upside-down rigid body names the same centre."""
    robot = SimRobot("pouring", BY_THE_BASE)
    flip = np.array([0.0, 1.0, 0.0, 0.0])  # 180° about x
    tracker = TrackedRobot(robot, LEVELS["none"], np.random.default_rng(0), {"bowl": flip})
    true, seen = robot.object_pose("bowl"), tracker.object_pose("bowl")
    assert np.allclose(seen.quaternion, quat_multiply(true.quaternion, flip))

    def centre(pose, symmetry):
        return turned(pose, symmetry, 2).position / 2 + pose.position / 2

    a, b = robot.object_symmetry("bowl"), tracker.object_symmetry("bowl")
    assert a is not None and b is not None and a.order == b.order == 4
    assert np.allclose(centre(true, a), centre(seen, b))
    assert robot.object_symmetry("cup") is None


def test_a_bowl_by_the_base_is_poured_into_from_a_side_the_arm_can_follow(skill):
    robot = SimRobot("pouring", BY_THE_BASE, seed=1)
    world = RobotWorld(robot, [skill])
    tracked = robot.object_pose("bowl")
    seen = world.object_pose("bowl")
    assert not np.allclose(seen.position, tracked.position)  # turned
    (choice,) = world.frames.log
    assert "bowl seen turned by" in choice
    # the tracked frame's plan is one the arm cannot follow
    tracked_error = float(choice.split("0°: ")[1].split(" cm")[0]) / 100
    assert tracked_error > GOAL_TOLERANCE_M
    # tracking noise does not turn it again; a move of the bowl chooses anew
    robot.move_object("bowl", 0.27, -0.25)
    robot.step(1)
    world.object_pose("bowl")
    assert len(world.frames.log) == 1
    robot.move_object("bowl", 0.40, -0.25)
    robot.step(1)
    world.object_pose("bowl")
    assert len(world.frames._chosen) == 1 and world.frames._chosen["bowl"][1][0] == pytest.approx(
        0.40, abs=0.01
    )

    robot = SimRobot("pouring", BY_THE_BASE, seed=1)
    status, _, _ = execute(robot, [skill])
    ok, why = tasks.success(robot, "pouring")
    assert ok, why


def test_a_robot_without_a_path_check_sees_every_object_as_tracked(skill):
    class Plain:
        """A robot with the required members only (cobt.robot.Robot)."""

        def __init__(self, robot):
            self.robot, self.dt, self.object_names = robot, robot.dt, robot.object_names

        time = property(lambda self: self.robot.time)

        def object_pose(self, name):
            return self.robot.object_pose(name)

    robot = SimRobot("pouring", BY_THE_BASE, seed=1)
    world = RobotWorld(Plain(robot), [skill])
    assert world.frames.symmetries == {}
    assert np.array_equal(world.object_pose("bowl").position, robot.object_pose("bowl").position)
