"""The simulated robot: Cartesian tracking, joint limits, a friction-only grasp, tasks, errors."""

import numpy as np
import pytest

from cobt.errors import SimulationError
from cobt.geometry import Pose, quat_angle, quat_from_yaw, quat_multiply, quat_to_matrix
from cobt.sim import model as mdl
from cobt.sim.robot import ELBOW_MIN_BEND, HOME_TCP, SimRobot
from cobt.sim.tasks import (
    MAX_YAW,
    MIN_SEPARATION,
    TASKS,
    WORKSPACE_X,
    WORKSPACE_Y,
    sample_placements,
    success,
)

DOWN = np.array([0.0, 1.0, 0.0, 0.0])  # TCP z along −base z


def down(yaw: float = 0.0) -> np.ndarray:
    return quat_multiply(quat_from_yaw(yaw), DOWN)


def min_jerk(s: float) -> float:
    return 10 * s**3 - 15 * s**4 + 6 * s**5


def stream_move(robot, position, duration, quaternion=DOWN, each_step=None):
    """Stream a minimum-jerk straight line from the current command to ``position``."""
    start = robot.target_pose()
    n = int(round(duration / robot.dt))
    q0 = start.quaternion
    q1 = np.asarray(quaternion, float)
    if np.dot(q0, q1) < 0:
        q1 = -q1
    for k in range(1, n + 1):
        s = min_jerk(k / n)
        q = q0 + (q1 - q0) * s  # nlerp: fine for the small turns used here
        robot.command(Pose.of(start.position + (np.asarray(position) - start.position) * s, q))
        robot.step()
        if each_step is not None:
            each_step(robot)


def peak_speed_duration(distance: float, peak_speed: float) -> float:
    """Duration of a minimum-jerk move whose peak speed is ``peak_speed`` (1.875 × mean)."""
    return 1.875 * distance / peak_speed


def test_home_has_the_gripper_open_and_pointing_down_above_the_table():
    robot = SimRobot()
    pose = robot.ee_pose()
    assert np.allclose(pose.position, HOME_TCP.position, atol=1e-4)
    assert 0.25 <= pose.position[2] - mdl.TABLE_TOP_Z <= 0.30
    assert quat_to_matrix(pose.quaternion)[:, 2] @ [0, 0, -1] > 0.999
    assert robot.gripper() < 0.01
    assert robot.dt == 0.002 and robot.time == 0.0


def test_tcp_follows_a_streamed_pose_within_2_mm():
    robot = SimRobot()
    errors, turns = [], []

    def track(r):
        errors.append(np.linalg.norm(r.ee_pose().position - r.target_pose().position))
        turns.append(quat_angle(r.ee_pose().quaternion, r.target_pose().quaternion))

    goal = np.array([0.55, 0.25, 0.08])
    distance = np.linalg.norm(goal - robot.ee_pose().position)
    stream_move(robot, goal, peak_speed_duration(distance, 0.6), down(0.4), each_step=track)
    robot.step(250)
    assert max(errors) < 0.002
    assert np.degrees(max(turns)) < 0.5
    assert np.linalg.norm(robot.ee_pose().position - goal) < 2e-4


def test_a_jump_of_the_command_is_reached_without_exceeding_180_deg_per_s():
    robot = SimRobot()
    fastest = 0.0
    for position, yaw in (
        ((0.62, 0.38, 0.03), -0.5),
        ((0.27, -0.38, 0.3), 1.5),
        ((0.4, 0, 0.2), 0),
    ):
        robot.command(Pose.of(position, down(yaw)))
        for _ in range(1500):
            robot.step()
            fastest = max(fastest, float(np.abs(robot.joint_velocities()).max()))
        assert np.linalg.norm(robot.ee_pose().position - position) < 1e-3
    assert fastest <= mdl.JOINT_SPEED_LIMIT
    assert fastest > 0.8 * mdl.JOINT_SPEED_LIMIT  # the jumps do drive joints near their limit


def test_joint_positions_stay_inside_their_limits_when_asked_to_wind_the_wrist():
    robot = SimRobot()
    # Turning the same way step after step would wind wrist 3 past 2π without the limit.
    for k in range(1, 13):
        robot.command(Pose.of((0.4, 0.0, 0.27), down(k * 1.0)))
        robot.step(400)
    limits = np.array(mdl.JOINT_LIMITS)
    assert np.all(np.abs(robot.joint_positions()) <= limits + 1e-3)


def test_a_target_out_of_reach_leaves_the_arm_elbow_up():
    """Straining for a target beyond the reach stretches the arm and stops there; the arm comes
    back elbow-up. Through the straight elbow the differential IK had flipped it into elbow-down
    (-1.6 rad here), and pours at the reach's edge flung their cup."""
    robot = SimRobot()
    down = robot.ee_pose().quaternion
    elbow = []
    for position in ((0.95, -0.4, 0.12), (0.55, -0.35, 0.12)):
        for _ in range(300):
            robot.command(Pose(np.array(position), down), 0.0)
            robot.step(5)
            elbow.append(robot.joint_positions()[2])
    assert min(elbow) >= ELBOW_MIN_BEND - 0.01
    assert elbow[-1] > 1.0
    assert np.linalg.norm(robot.ee_pose().position - (0.55, -0.35, 0.12)) < 0.005


def test_the_cube_is_held_by_friction_while_carried_and_then_rests_in_the_tray():
    robot = SimRobot(placements={"cube": (0.45, 0.18, 0.3), "tray": (0.45, -0.15, -0.2)})
    cube = robot.object_pose("cube")
    grasp = down(0.3)  # fingers square to two faces of the turned cube
    stream_move(robot, cube.position + [0, 0, 0.12], 1.2, grasp)
    stream_move(robot, cube.position + [0, 0, 0.003], 0.8, grasp)
    robot.step(150)
    robot.command(gripper=1.0)
    robot.step(400)
    assert 0.45 < robot.gripper() < 0.6  # stopped by a 4 cm cube, not closed

    held = robot.object_pose("cube").relative_to(robot.ee_pose())
    offsets = []

    def hold(r):
        now = r.object_pose("cube").relative_to(r.ee_pose())
        offsets.append(np.linalg.norm(now.position - held.position))

    lift = robot.target_pose().position + [0, 0, 0.15]
    stream_move(robot, lift, 0.8, grasp, each_step=hold)
    tray = robot.object_pose("tray")
    over_tray = np.array([tray.position[0], tray.position[1], lift[2]])
    distance = np.linalg.norm(over_tray - lift)
    assert distance > 0.3
    speeds = []
    stream_move(
        robot,
        over_tray,
        peak_speed_duration(distance, 0.4),
        grasp,
        each_step=lambda r: (hold(r), speeds.append(np.linalg.norm(r.object_velocity("cube")[0]))),
    )
    assert max(speeds) > 0.35  # really carried at ~0.4 m/s
    assert max(offsets) < 0.01
    place = tray.position + [0, 0, mdl.CUBE_HALF + 0.012]
    stream_move(robot, place, 1.0, grasp, each_step=hold)
    assert max(offsets) < 0.01
    robot.step(150)
    robot.command(gripper=0.0)
    robot.step(400)
    stream_move(robot, place + [0, 0, 0.15], 1.0, grasp)
    robot.step(300)
    ok, why = success(robot, "pick_place")
    assert ok, why


def test_success_is_false_while_the_cube_is_still_on_the_table():
    robot = SimRobot()
    robot.step(50)
    ok, why = success(robot, "pick_place")
    assert not ok
    assert "outside the inner bounds" in why


def test_the_model_attaches_nothing_by_constraints():
    robot = SimRobot()
    assert robot.model.neq == 0
    assert robot.model.nmocap == 0
    assert robot.model.opt.cone == 1  # elliptic friction cones
    assert robot.model.opt.timestep == robot.dt == 0.002


def test_unknown_object_names_are_reported_with_the_valid_names():
    robot = SimRobot()
    with pytest.raises(SimulationError, match="cube, tray"):
        robot.object_pose("sponge")
    with pytest.raises(SimulationError, match="cube, tray"):
        SimRobot(placements={"sponge": (0.4, 0.0, 0.0)})
    with pytest.raises(SimulationError, match="pick_place"):
        SimRobot(task="juggling")


def test_objects_cannot_be_placed_off_the_table():
    with pytest.raises(SimulationError, match="on the table"):
        SimRobot(placements={"cube": (2.5, 0.0, 0.0)})
    robot = SimRobot()
    with pytest.raises(SimulationError, match="on the table"):
        robot.move_object("tray", 0.4, float("nan"))


def test_bad_commands_are_rejected():
    robot = SimRobot()
    with pytest.raises(SimulationError, match="gripper command"):
        robot.command(gripper=1.5)
    with pytest.raises(SimulationError, match="finite"):
        robot.command(Pose(np.array([np.nan, 0, 0]), np.array([1.0, 0, 0, 0])))


def test_placements_put_objects_at_rest_where_asked():
    robot = SimRobot(placements={"cube": (0.3, 0.3, 0.25), "tray": (0.6, -0.25, -0.4)})
    robot.step(100)
    cube, tray = robot.object_pose("cube"), robot.object_pose("tray")
    assert np.allclose(cube.position, [0.3, 0.3, mdl.CUBE_HALF], atol=1e-3)
    assert np.allclose(tray.position, [0.6, -0.25, mdl.TRAY_BASE_THICKNESS], atol=1e-3)
    assert quat_angle(cube.quaternion, quat_from_yaw(0.25)) < 1e-3
    assert quat_angle(tray.quaternion, quat_from_yaw(-0.4)) < 1e-3


def test_move_object_relocates_a_resting_object_and_keeps_its_heading():
    robot = SimRobot(placements={"cube": (0.35, 0.2, 0.3)})
    robot.move_object("cube", 0.5, 0.3)
    robot.step(100)
    cube = robot.object_pose("cube")
    assert np.allclose(cube.position, [0.5, 0.3, mdl.CUBE_HALF], atol=1e-3)
    assert quat_angle(cube.quaternion, quat_from_yaw(0.3)) < 1e-3
    assert np.linalg.norm(robot.object_velocity("cube")[0]) < 1e-3


def test_sampled_placements_lie_in_the_workspace_apart_and_in_the_asked_direction():
    rng = np.random.default_rng(3)
    default = TASKS["pick_place"].layout()
    demo_dy = default["tray"][1] - default["cube"][1]
    for reverse in (False, True):
        for _ in range(50):
            p = sample_placements("pick_place", rng, reverse=reverse)
            for x, y, yaw in p.values():
                assert WORKSPACE_X[0] <= x <= WORKSPACE_X[1]
                assert WORKSPACE_Y[0] <= y <= WORKSPACE_Y[1]
                assert abs(yaw) <= MAX_YAW
            (cx, cy, _), (tx, ty, _) = p["cube"], p["tray"]
            assert np.hypot(tx - cx, ty - cy) >= MIN_SEPARATION
            assert np.sign(ty - cy) == (-np.sign(demo_dy) if reverse else np.sign(demo_dy))
    mirrored = {"cube": (0.4, -0.2, 0.0), "tray": (0.4, 0.2, 0.0)}
    p = sample_placements("pick_place", rng, reverse=True, reference=mirrored)
    assert p["tray"][1] < p["cube"][1]


def test_sampling_is_deterministic_for_a_seed():
    a = sample_placements("pick_place", np.random.default_rng(7))
    b = sample_placements("pick_place", np.random.default_rng(7))
    assert a == b


def test_the_ik_builds_minks_qp_bit_for_bit():
    """_FastQP is mink.build_ik of the IK's task and limits, the same floats exactly: at random
    joint configurations (some against their limits) and random targets, and at two horizons."""
    import mink

    from cobt.sim.robot import IK_DAMPING, _DifferentialIK, home_configuration

    ik = _DifferentialIK(home_configuration())
    assert ik._fast is not None  # mink's native Lie operations are installed
    rng = np.random.default_rng(3)
    lower, upper = ik.limits[0].lower, ik.limits[0].upper
    for i in range(40):
        q = rng.uniform(lower - 0.1, upper + 0.1) if i % 4 == 0 else rng.uniform(lower, upper)
        ik.q[:] = q
        position = rng.uniform([0.2, -0.4, 0.9], [0.7, 0.4, 1.3])
        quaternion = rng.normal(size=4)
        quaternion /= np.linalg.norm(quaternion)
        ik.set_target(position, quaternion)
        ik.task.set_target(mink.SE3(np.concatenate([quaternion, position])))
        ik.configuration.update()
        horizon = (0.002, 0.05)[i % 2]
        expected = mink.build_ik(
            ik.configuration, [ik.task], horizon, damping=IK_DAMPING, limits=ik.limits
        )
        p, c, g, h = ik._fast.problem(horizon)
        for got, want in ((p, expected.P), (c, expected.q), (g, expected.G), (h, expected.h)):
            assert got.shape == want.shape
            assert got.tobytes() == want.tobytes()
