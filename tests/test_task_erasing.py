"""The erasing task: the duster and whiteboard scene, the wiped-strip tracker, the recorded
demonstration's six actions, and record → learn → run (design §10)."""

import mujoco
import numpy as np
import pytest
from synthetic import NEAR_GOAL_LABELS, NEAR_GOAL_STATES

from cobt import pipeline
from cobt.demonstration import from_arrays
from cobt.geometry import quat_from_yaw, quat_to_matrix
from cobt.sim.reactive import ReactiveHarness
from cobt.sim.recorder import record
from cobt.sim.robot import SimRobot
from cobt.sim.scenes import erasing
from cobt.sim.tasks import get_task, sample_placements, success
from cobt.sim.trial import run_trial


@pytest.fixture(scope="module")
def demo():
    rec = record("erasing", seed=3)
    return from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source="record:erasing:3")


@pytest.fixture(scope="module")
def skill(demo):
    return pipeline.learn(demo, "erase")


def _set_duster(robot: SimRobot, board_xy, height: float, yaw: float) -> None:
    """Put the duster's felt centre over board-frame point ``board_xy``, its underside ``height``
    above the board's top, turned like the board plus ``yaw``; physics is not stepped."""
    board = robot.object_pose("board")
    rot = quat_to_matrix(board.quaternion)
    spot = board.position + rot @ [board_xy[0], board_xy[1], height + erasing.GRASP_HEIGHT]
    board_yaw = np.arctan2(rot[1, 0], rot[0, 0])
    adr = robot.model.jnt_qposadr[robot.model.joint("duster").id]
    robot.data.qpos[adr : adr + 3] = spot
    robot.data.qpos[adr + 3 : adr + 7] = quat_from_yaw(board_yaw + yaw)
    mujoco.mj_forward(robot.model, robot.data)


def _stroke(robot: SimRobot, x_from: float, x_to: float, height: float) -> float:
    tracker = robot.observers["wiping"]
    for x in np.linspace(x_from, x_to, 60):
        _set_duster(robot, (x, 0.0), height, 0.0)
        tracker.look()
    return tracker.fraction


def test_scene_compiles_with_the_duster_resting_on_its_felt_and_the_board_flat():
    robot = SimRobot("erasing")
    robot.step(250)
    duster, board = robot.object_pose("duster"), robot.object_pose("board")
    assert duster.position[2] == pytest.approx(erasing.GRASP_HEIGHT, abs=0.002)
    assert board.position[2] == pytest.approx(2 * erasing.BOARD_HALF[2], abs=0.001)
    assert np.linalg.norm(duster.position[:2] - (0.45, 0.22)) < 1e-3
    assert get_task("erasing").target == "duster"


def test_a_stroke_along_the_strip_in_contact_wipes_it():
    robot = SimRobot("erasing", {"board": (0.45, -0.2, 0.3)})
    start = erasing.STRIP_X[0] + erasing.FELT_HALF[0]
    end = erasing.STRIP_X[1] - erasing.FELT_HALF[0]
    # 1 mm into the board: the contact exists.
    assert _stroke(robot, start, end, -0.001) == pytest.approx(1.0)


def test_the_same_stroke_without_contact_wipes_nothing():
    robot = SimRobot("erasing", {"board": (0.45, -0.2, 0.3)})
    start = erasing.STRIP_X[0] + erasing.FELT_HALF[0]
    assert _stroke(robot, start, erasing.STRIP_X[1], 0.01) == 0.0


def test_half_a_stroke_wipes_half_the_strip_and_fails_the_check():
    robot = SimRobot("erasing")
    middle = sum(erasing.STRIP_X) / 2
    fraction = _stroke(
        robot, erasing.STRIP_X[0] + erasing.FELT_HALF[0], middle - erasing.FELT_HALF[0], -0.001
    )
    assert 0.45 <= fraction <= 0.55
    ok, why = success(robot, "erasing")
    assert not ok and "of the marked strip wiped" in why


def test_the_robot_calls_its_observers_after_every_physics_step():
    robot = SimRobot("erasing")
    calls = []
    robot.observers["probe"] = lambda: calls.append(robot.time)
    robot.step(3)
    assert calls == pytest.approx([0.002, 0.004, 0.006])


def test_trial_placements_keep_the_duster_off_the_board():
    rng = np.random.default_rng(5)
    reach = np.hypot(*erasing.FELT_HALF[:2])
    for k in range(200):
        p = sample_placements("erasing", rng, reverse=k % 2 == 1)
        (dx, dy, _), (bx, by, byaw) = p["duster"], p["board"]
        c, s = np.cos(byaw), np.sin(byaw)
        local = np.array([c * (dx - bx) + s * (dy - by), -s * (dx - bx) + c * (dy - by)])
        # The duster's footprint lies within ``reach`` of its frame: that disc is clear of the board.
        gap = np.maximum(np.abs(local) - np.array(erasing.BOARD_HALF[:2]), 0.0)
        assert np.hypot(*gap) > reach, (k, p)


def test_a_recorded_demonstration_gives_the_six_action_table(skill):
    assert [str(s) for s in skill.states] == NEAR_GOAL_STATES
    assert [a.label for a in skill.actions] == NEAR_GOAL_LABELS
    assert not skill.conflicts
    # The wipe runs relative to the board, so it follows the board wherever it lies.
    assert skill.actions[3].primitive.relative_object == "board"


def test_record_learn_run_wipes_the_strip_from_a_new_layout(skill):
    result = run_trial(skill, "erasing", seed=11, reverse=True)
    assert result.success, result.reason


def test_the_tree_follows_a_duster_and_a_board_moved_while_it_runs(skill):
    harness = ReactiveHarness(skill, "erasing", seed=500)
    result = run_trial(skill, "erasing", seed=500, perturb=harness)
    assert [line.split("moved ")[1].split()[0] for line in harness.log] == ["duster", "board"]
    assert result.success, (result.reason, harness.log)
