"""Symmetric objects' frames (cobt.symmetry): an object that looks the same turned is run in the
equivalent frame that keeps the arm within its comfortable reach, chosen once, the same for every
goal and grounded state of the tree; other objects, and comfortable plans, keep the tracked frame."""

import numpy as np
import pytest

from cobt import pipeline
from cobt.demonstration import from_arrays
from cobt.executor import RobotWorld, execute
from cobt.geometry import Pose, Symmetry, quat_from_yaw, quat_multiply, upright_yaw
from cobt.sim.cell import TrackedRobot, cell_model
from cobt.sim.recorder import record
from cobt.sim.robot import SimRobot
from cobt.sim.scenes import pouring as scene
from cobt.sim.tasks import success
from cobt.symmetry import COMFORT_REACH_M, plan_stretch

SQUARE = Symmetry(4, np.array([0.0, 0.0, 1.0]), np.array([-0.06, 0.0, 0.0]))


def test_a_square_turned_four_quarters_is_its_own_frame_and_keeps_its_centre():
    pose = Pose.of([0.5, 0.1, 0.02], quat_from_yaw(0.3))
    centre = pose.compose(Pose.of(SQUARE.point)).position
    for k in range(4):
        turned = SQUARE.turned(pose, k)
        assert np.allclose(turned.compose(Pose.of(SQUARE.point)).position, centre)
        assert upright_yaw(turned.quaternion) == pytest.approx(
            np.angle(np.exp(1j * (0.3 + k * np.pi / 2)))
        )
    back = SQUARE.turned(SQUARE.turned(pose, 3), 1)
    assert np.allclose(back.position, pose.position) and np.allclose(
        abs(np.dot(back.quaternion, pose.quaternion)), 1.0
    )


def test_the_bowl_is_square_about_its_floor_centre_and_the_cup_declares_nothing():
    robot = SimRobot("pouring")
    sym = robot.object_symmetry("bowl")
    assert sym.order == 4
    bowl = robot.object_pose("bowl")
    assert np.allclose(bowl.compose(Pose.of(sym.point)).position, scene.bowl_centre(bowl))
    assert robot.object_symmetry("cup") is None


def test_a_tracker_convention_reports_the_same_equivalent_frames():
    robot = SimRobot("pouring")
    turn = quat_multiply(quat_from_yaw(0.7), [np.cos(0.4), np.sin(0.4), 0.0, 0.0])
    tracked = TrackedRobot(robot, cell_model("none"), np.random.default_rng(0), {"bowl": turn})
    plain, seen = robot.object_pose("bowl"), tracked.object_pose("bowl")
    for k in range(4):
        a = robot.object_symmetry("bowl").turned(plain, k)
        b = tracked.object_symmetry("bowl").turned(seen, k)
        assert np.allclose(a.position, b.position)
        turned_a = upright_yaw(a.quaternion) - upright_yaw(plain.quaternion)
        turned_b = upright_yaw(b.quaternion) - upright_yaw(seen.quaternion)
        assert np.exp(1j * turned_a) == pytest.approx(np.exp(1j * turned_b))
        assert np.exp(1j * turned_a) == pytest.approx(np.exp(1j * k * np.pi / 2))


@pytest.fixture(scope="module")
def skill():
    rec = record("pouring", seed=0)
    demo = from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source="record:0")
    return pipeline.learn(demo, "pour")


CUP = (0.35, 0.0, 0.2)
FAR_CORNERS = ((0.6, 0.37, 0.25), (0.6, -0.37, -0.25))


def _tracked_stretch(robot, skill) -> float:
    return plan_stretch([skill], robot.ee_pose(), robot.object_pose, "bowl")


def test_a_bowl_in_easy_reach_keeps_its_tracked_frame(skill):
    robot = SimRobot("pouring", {"cup": CUP, "bowl": (0.45, -0.25, 0.1)})
    assert _tracked_stretch(robot, skill) <= COMFORT_REACH_M
    assert RobotWorld(robot, [skill]).turns_ == {"bowl": 0}


def test_a_bowl_at_the_far_edge_is_poured_into_in_a_frame_that_keeps_the_arm_in_reach(skill):
    # The pour's wrist swings out along its direction: one far corner or the other stretches the
    # arm, depending on the direction demonstrated.
    robots = [SimRobot("pouring", {"cup": CUP, "bowl": corner}) for corner in FAR_CORNERS]
    robot = max(robots, key=lambda r: _tracked_stretch(r, skill))
    assert _tracked_stretch(robot, skill) > COMFORT_REACH_M
    world = RobotWorld(robot, [skill])
    k = world.turns_["bowl"]
    assert k != 0
    sym = robot.object_symmetry("bowl")
    turned = plan_stretch(
        [skill],
        robot.ee_pose(),
        lambda o: sym.turned(robot.object_pose(o), k) if o == "bowl" else robot.object_pose(o),
        "bowl",
    )
    assert turned < _tracked_stretch(robot, skill)
    # the goals and the grounded states see the bowl in the one turned frame
    assert np.allclose(
        world.object_pose("bowl").position, sym.turned(robot.object_pose("bowl"), k).position
    )
    status, _, _ = execute(robot, [skill])
    ok, why = success(robot, "pouring")
    assert ok, why


def test_a_bowl_moved_to_the_far_edge_has_its_frame_chosen_again(skill):
    # Chosen when the tree starts, the frame would stay the tracked one for a bowl that someone
    # then moves to the far edge (a reactive trial); moved by more than the threshold, the
    # goals relative to it jump anyway, and the frame is chosen again for the plan from there.
    robot = SimRobot("pouring", {"cup": CUP, "bowl": (0.45, -0.25, 0.1)})
    world = RobotWorld(robot, [skill])
    assert world.turns_ == {"bowl": 0}
    far = max(
        FAR_CORNERS,
        key=lambda c: _tracked_stretch(SimRobot("pouring", {"cup": CUP, "bowl": c}), skill),
    )
    robot.move_object("bowl", far[0], far[1], far[2])
    robot.step(1)  # a new instant: the view reads the objects again
    world.object_pose("bowl")
    assert world.turns_["bowl"] != 0
