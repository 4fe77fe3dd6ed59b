"""The drawer task: its scene, success check, trial placements, demonstration and one trial."""

import mujoco
import numpy as np
import pytest
from synthetic import PICK_PLACE_TABLE

from cobt import pipeline
from cobt.demonstration import from_arrays
from cobt.errors import SimulationError
from cobt.sim.reactive import ReactiveHarness
from cobt.sim.recorder import record
from cobt.sim.robot import SimRobot
from cobt.sim.scenes.drawer import (
    CABINET_REGION,
    DRAWER_TRAVEL,
    HANDLE_CLOSED_X,
    OPEN_REQUIRED,
    drawer_opening,
)
from cobt.sim.tasks import MIN_DIRECTION_DY, sample_placements, success
from cobt.sim.trial import run_trial


def _open(robot: SimRobot, travel: float) -> None:
    m = robot.model
    robot.data.qpos[m.jnt_qposadr[m.joint("drawer").id]] = travel
    robot.step(50)


@pytest.fixture(scope="module")
def skill():
    rec = record("drawer", seed=1)
    demo = from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source="record:drawer:1")
    return pipeline.learn(demo, "drawer")


def test_scene_tracks_the_drawer_inside_the_cabinet_and_places_only_the_cabinet():
    robot = SimRobot("drawer", {"cabinet": (0.3, -0.2, 0.3)})
    assert robot.object_names == ("cabinet", "drawer")
    assert robot.free_objects == ("cabinet",)
    cabinet, handle = robot.object_pose("cabinet"), robot.object_pose("drawer")
    # The closed handle sits HANDLE_CLOSED_X along the cabinet's x from its frame.
    expected = cabinet.position[:2] + HANDLE_CLOSED_X * np.array([np.cos(0.3), np.sin(0.3)])
    assert np.allclose(handle.position[:2], expected, atol=1e-6)
    with pytest.raises(SimulationError, match="drawer.*cabinet"):
        SimRobot("drawer", {"drawer": (0.3, 0.2, 0.0)})


def test_pulling_the_handle_slides_the_drawer_towards_the_robot_and_the_cabinet_stays():
    robot = SimRobot("drawer")
    before = robot.object_pose("drawer").position
    _open(robot, 0.15)
    after = robot.object_pose("drawer").position
    assert after[0] == pytest.approx(before[0] - 0.15, abs=1e-3)  # yaw 0: along −x
    assert drawer_opening(robot) == pytest.approx(0.15, abs=1e-3)
    robot.step(250)  # the damped slide does not drift, the heavy cabinet does not move
    assert drawer_opening(robot) == pytest.approx(0.15, abs=1e-3)
    assert np.linalg.norm(robot.object_velocity("drawer")[0]) < 1e-3


def test_the_tracked_drawer_reports_its_frame_velocity_along_the_slide():
    robot = SimRobot("drawer", {"cabinet": (0.33, 0.2, 0.5)})
    m = robot.model
    robot.data.qvel[m.jnt_dofadr[m.joint("drawer").id]] = 0.1  # m/s, opening
    mujoco.mj_forward(m, robot.data)
    linear, angular = robot.object_velocity("drawer")
    assert np.allclose(linear, [-0.1 * np.cos(0.5), -0.1 * np.sin(0.5), 0.0], atol=1e-9)
    assert np.allclose(angular, 0.0)


def test_success_needs_the_drawer_open_with_the_gripper_open_and_clear():
    robot = SimRobot("drawer")
    ok, why = success(robot, "drawer")
    assert not ok and "drawer open 0.0 cm" in why
    _open(robot, OPEN_REQUIRED - 0.01)
    assert not success(robot, "drawer")[0]
    _open(robot, DRAWER_TRAVEL - 0.02)
    ok, why = success(robot, "drawer")
    assert ok, why
    robot.command(gripper=1.0)
    robot.step(400)
    ok, why = success(robot, "drawer")
    assert not ok and "gripper not open" in why


def test_trial_placements_keep_the_handle_to_the_demonstrated_side_or_the_other_when_reversed():
    rng = np.random.default_rng(3)
    for reverse in (False, True):
        for _ in range(50):
            p = sample_placements("drawer", rng, reverse=reverse)
            assert set(p) == {"cabinet"}
            x, y, yaw = p["cabinet"]
            assert CABINET_REGION[0][0] <= x <= CABINET_REGION[0][1]
            handle_y = y + HANDLE_CLOSED_X * np.sin(yaw)
            # The demonstration's cabinet stands at +y of the robot's home.
            assert (-handle_y if reverse else handle_y) >= MIN_DIRECTION_DY


def test_a_reactive_move_carries_the_drawer_with_the_cabinet_within_its_region(skill):
    robot = SimRobot("drawer")
    offset = robot.object_pose("drawer").relative_to(robot.object_pose("cabinet")).position
    harness = ReactiveHarness(skill, "drawer", seed=0)
    for _ in range(5):
        harness._jump_in_region(robot, "cabinet")
        x, y = robot.object_pose("cabinet").position[:2]
        assert CABINET_REGION[0][0] <= x <= CABINET_REGION[0][1]
        assert CABINET_REGION[1][0] <= y <= CABINET_REGION[1][1]
        moved = robot.object_pose("drawer").relative_to(robot.object_pose("cabinet")).position
        assert np.allclose(moved, offset, atol=1e-6)
    assert len(harness.log) == 5 and all("moved cabinet" in line for line in harness.log)


def test_a_recorded_demonstration_gives_the_five_action_table_pulling_relative_to_the_cabinet(
    skill,
):
    assert (skill.target, skill.goal) == ("drawer", "cabinet")
    assert [(a.pre, a.eff) for a in skill.actions] == PICK_PLACE_TABLE
    assert not skill.conflicts
    # The pull's goal is the cabinet's pose ∘ the demonstrated transform: along the slide.
    assert skill.actions[2].primitive.relative_object == "cabinet"


def test_another_demonstrator_seed_gives_the_same_table():
    rec = record("drawer", seed=2)
    skill = pipeline.learn(from_arrays(rec.t, rec.ee, rec.gripper, rec.objects), "drawer")
    assert [(a.pre, a.eff) for a in skill.actions] == PICK_PLACE_TABLE, [
        str(s) for s in skill.states
    ]
    assert not skill.conflicts


def test_the_learned_tree_opens_the_drawer_in_a_reversed_trial(skill):
    result = run_trial(skill, "drawer", seed=11, reverse=True)
    assert result.success, result.reason
