"""The pouring task: its scene (a cup of balls, a bowl), its success check, the demonstrator's tilt
and the whole path from one recorded demonstration to a successful trial."""

import numpy as np
import pytest
from synthetic import NEAR_GOAL_LABELS, NEAR_GOAL_STATES

from cobt import pipeline
from cobt.demonstration import from_arrays
from cobt.errors import SimulationError
from cobt.geometry import quat_to_matrix
from cobt.sim.recorder import Move, Plan, record
from cobt.sim.robot import SimRobot
from cobt.sim.scenes import pouring as scene
from cobt.sim.tasks import success
from cobt.sim.trial import run_trial

SEED = 0  # the recorder seed of the demonstration used here


def balls(robot: SimRobot) -> np.ndarray:
    """(N_BALLS, 3) world positions of the cup's balls."""
    return np.array(
        [
            robot.data.xpos[robot.model.body(scene.ball_body("cup", k)).id]
            for k in range(scene.N_BALLS)
        ]
    )


def in_cup(robot: SimRobot) -> np.ndarray:
    """Which balls lie inside the cup's walls, below its rim."""
    cup = robot.object_pose("cup")
    local = (balls(robot) - cup.position) @ quat_to_matrix(cup.quaternion)
    inner = scene.CUP_HALF - scene.CUP_WALL
    rim = scene.CUP_HEIGHT - scene.GRASP_HEIGHT
    return (
        (np.abs(local[:, :2]).max(axis=1) < inner)
        & (local[:, 2] > -scene.GRASP_HEIGHT)
        & (local[:, 2] < rim)
    )


@pytest.fixture(scope="module")
def skill():
    rec = record("pouring", seed=SEED)
    demo = from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source=f"record:{SEED}")
    return pipeline.learn(demo, "pour")


def test_the_balls_start_inside_the_cup_wherever_it_is_placed_and_move_with_it():
    robot = SimRobot("pouring", {"cup": (0.3, 0.3, 0.6), "bowl": (0.55, -0.2, -0.3)})
    robot.step(150)
    assert in_cup(robot).all()
    robot.move_object("cup", 0.5, 0.1)
    robot.step(150)
    assert in_cup(robot).all()
    assert np.allclose(robot.object_pose("cup").position[:2], [0.5, 0.1], atol=2e-3)


def test_success_counts_the_balls_inside_the_bowl():
    robot = SimRobot("pouring")
    ok, why = success(robot, "pouring")
    assert not ok and f"only 0 of {scene.N_BALLS} balls" in why
    # Put the balls into the bowl by hand (a test of the check, not of the physics).
    centre = scene.bowl_centre(robot.object_pose("bowl"))
    for k in range(scene.N_BALLS):
        body = robot.model.body(scene.ball_body("cup", k))
        adr = robot.model.jnt_qposadr[body.jntadr[0]]
        robot.data.qpos[adr : adr + 3] = centre + [
            0.01 * (k % 5) - 0.02,
            0.01 * (k // 5) - 0.02,
            0.02,
        ]
    robot.step(300)
    ok, why = success(robot, "pouring")
    assert ok, why
    assert f"{scene.N_BALLS} of {scene.N_BALLS} balls in the bowl" in why
    assert scene.balls_in_bowl(robot) == scene.N_BALLS
    # Four balls out leaves 16 of 20: still 80 %; five out is too few.
    for k in range(5):
        body = robot.model.body(scene.ball_body("cup", k))
        adr = robot.model.jnt_qposadr[body.jntadr[0]]
        robot.data.qpos[adr : adr + 3] = (0.3 + 0.02 * k, 0.35, 0.01)
    robot.step(50)
    assert scene.balls_in_bowl(robot) == scene.N_BALLS - 5
    assert not success(robot, "pouring")[0]


def test_a_full_cup_set_down_in_the_bowl_is_not_a_pour():
    # Negative test of the check: every ball is in the bowl's footprint, below its rim, but in
    # the cup; the robot is at home, the gripper open.
    robot = SimRobot("pouring", {"cup": (0.3, 0.3, 0.0), "bowl": (0.55, -0.2, 0.0)})
    centre = scene.bowl_centre(robot.object_pose("bowl"))
    robot.move_object("cup", centre[0], centre[1])
    robot.step(400)
    assert in_cup(robot).all()
    ok, why = success(robot, "pouring")
    assert not ok
    assert f"only 0 of {scene.N_BALLS} balls" in why and "the cup stands in the bowl" in why


def test_a_move_tilts_about_its_horizontal_axis_within_its_span_and_plans_without_tilt_have_none():
    move = Move(
        1.0, 2.0, np.zeros((4, 3)), tilt=2.0, tilt_axis=(0.0, 1.0, 0.0), tilt_span=(0.25, 0.75)
    )
    t = np.array([1.0, 1.5, 2.0, 2.5, 3.0])
    tilt = move.tilted(t)
    assert np.allclose(tilt[:2], 0.0) and np.allclose(tilt[3:], [0.0, 2.0, 0.0])
    assert np.allclose(tilt[2], [0.0, 1.0, 0.0])  # half way at the span's middle
    plan = Plan(start=np.zeros(3), start_yaw=0.0, moves=[Move(0.0, 1.0, np.zeros((4, 3)))])
    assert plan.tilts(t) is None
    plan.moves.append(move.shifted(0.0))
    assert np.allclose(plan.tilts(np.array([2.0]))[0], [0.0, 2.0, 0.0])
    with pytest.raises(SimulationError, match="horizontal unit vector"):
        Move(0.0, 1.0, np.zeros((4, 3)), tilt=1.0, tilt_axis=(0.0, 0.0, 1.0))


def test_a_recorded_pour_gives_the_six_action_table_and_tilts_the_cup(skill):
    assert [str(s) for s in skill.states] == NEAR_GOAL_STATES
    assert [a.label for a in skill.actions] == NEAR_GOAL_LABELS
    assert not skill.conflicts
    pour = skill.actions[3]
    assert pour.primitive.relative_object == "bowl"
    # The tipping hand clears the bowl: nothing knocked it while the cup was poured and set down
    # (the learner warns when an action's unheld relative object moves).
    assert not skill.warnings, skill.warnings


def test_the_pour_faces_across_the_bowl_and_away_from_the_wall_it_is_set_down_beside():
    from cobt.geometry import quat_from_yaw
    from cobt.sim.demonstrators.pouring import pouring_direction

    rng = np.random.default_rng(7)
    for cup_yaw, bowl_yaw in rng.uniform(-np.pi, np.pi, (200, 2)):
        bowl_x = quat_to_matrix(quat_from_yaw(bowl_yaw))[:, 0]
        bowl_y = np.array([-bowl_x[1], bowl_x[0], 0.0])
        pour = pouring_direction(cup_yaw, bowl_x)
        # normal to one of the cup's faces ...
        turn = np.arctan2(pour[1], pour[0]) - cup_yaw
        assert abs(np.sin(2 * turn)) < 1e-9
        # ... within 45° of the bowl's y axis, and not towards its +x wall
        assert abs(pour @ bowl_y) >= np.cos(np.pi / 4) - 1e-9
        assert pour @ bowl_x <= 1e-9


@pytest.mark.parametrize("seed", [0, 74891, 56776])
def test_the_pour_stays_close_enough_to_the_set_down_spot_for_o_near(seed):
    # o=near holds once the cup is 5 cm closer to where it is set down than it started, and it
    # must go on holding all through the pour; trials start the cup as close as 15 cm to that
    # spot, so from the rest above the bowl to the set-down the cup keeps within 10.5 cm of it.
    # (Seed 74891's pour leaned towards the +x wall and rested 12.1 cm from the spot; and every
    # seed lifted the cup 30 cm over that wall, up to 15.7 cm from it.)
    from cobt.sim import recorder as rec
    from cobt.sim.demonstrators.pouring import pouring_plan

    rng = np.random.default_rng(seed)
    robot = SimRobot("pouring", rec._demo_layout("pouring", rng), seed=seed)
    plan = pouring_plan(robot, rng)
    tip = next(m for m in plan.moves if m.tilt > 0)
    release = next(t for t, value in plan.gripper if value == 0.0 and t > tip.start)
    positions, _ = plan.at(np.linspace(tip.start, release, 400))
    gap = float(np.linalg.norm(positions - positions[-1], axis=1).max())
    assert gap <= 0.105, f"the cup goes {gap * 100:.1f} cm from the set-down spot"


def test_the_hand_keeps_clear_of_the_bowl_while_it_tips_the_cup():
    from cobt.geometry import quat_multiply
    from cobt.sim import recorder as rec
    from cobt.sim.demonstrators import pouring as demonstrator
    from cobt.sim.robot import SimRobot
    from cobt.sim.tasks import sample_placements

    robot = SimRobot("pouring", sample_placements("pouring", np.random.default_rng(3)), seed=3)
    hand = rec.hand_outline(robot)
    assert hand.shape[1] == 3 and np.ptp(hand[:, 2]) > 0.1  # the wrist coupling is 13 cm up
    bowl = robot.object_pose("bowl")
    at = demonstrator.scene.bowl_centre(bowl) + [0.03, 0.025, 0.0]
    axis = np.array([1.0, 0.0, 0.0])
    height = demonstrator._tipping_height(hand, at, np.pi / 2, axis, bowl)
    positions = np.array([[*at[:2], height]] * 2)
    upright = quat_multiply([np.cos(np.pi / 4), 0, 0, np.sin(np.pi / 4)], rec.DOWN)
    tipped = quat_multiply(
        rec.rotation_from_vector(np.array([axis * demonstrator.POUR_TILT[1]])), upright[None]
    )[0]
    clear = demonstrator._hand_over_bowl(hand, positions, np.array([upright, tipped]), bowl)
    assert clear >= demonstrator.HAND_CLEARANCE - 1e-9
    lower = positions - [0.0, 0.0, 0.02]
    assert demonstrator._hand_over_bowl(hand, lower, np.array([upright, tipped]), bowl) < (
        demonstrator.HAND_CLEARANCE
    )


def test_one_recording_learned_pours_the_balls_into_the_bowl_from_a_new_start(skill):
    result = run_trial(skill, "pouring", seed=100)
    assert result.success, result.reason
    assert "balls in the bowl" in result.reason
