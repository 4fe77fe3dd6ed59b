"""What a real cell brings (``--perturb``): a tracker that is noisy, late and drops frames, and
objects whose mass and friction differ from the demonstration's (cobt.sim.cell)."""

import numpy as np
import pytest

from cobt.errors import ExecutionError
from cobt.sim.cell import (
    LEVELS,
    CellModel,
    TrackedRobot,
    cell_model,
    cell_rng,
    object_sizes,
    size_rng,
    vary_objects,
)
from cobt.sim.robot import SimRobot


@pytest.fixture
def robot():
    return SimRobot(task="pick_place", seed=0)


def test_a_late_tracker_reports_where_the_object_was_latency_ago(robot):
    late = TrackedRobot(robot, CellModel("late", latency_s=0.02), cell_rng(0))
    before = robot.object_pose("cube").position.copy()
    x, y = before[0] + 0.05, before[1]
    robot.move_object("cube", x, y)
    late.step(5)  # 10 ms: the tracker has not seen the move yet
    np.testing.assert_allclose(late.object_pose("cube").position, before, atol=1e-6)
    late.step(10)  # 30 ms
    assert abs(late.object_pose("cube").position[0] - x) < 1e-3


def test_tracking_noise_has_the_levels_spread_and_the_seed_fixes_it(robot):
    def samples(seed):
        tracked = TrackedRobot(robot, CellModel("noisy", position_noise_m=0.001), cell_rng(seed))
        out = []
        for _ in range(200):
            tracked._record()
            out.append(tracked.object_pose("tray").position)
        return np.array(out)

    a = samples(1)
    spread = a.std(axis=0)
    assert np.all((spread > 0.0007) & (spread < 0.0013)), spread
    np.testing.assert_array_equal(a, samples(1))
    assert not np.array_equal(a, samples(2))


def test_a_dropped_frame_repeats_the_last_report(robot):
    blind = TrackedRobot(robot, CellModel("blind", drop_rate=1.0), cell_rng(0))
    before = blind.object_pose("cube").position.copy()
    robot.move_object("cube", before[0] + 0.05, before[1])
    blind.step(20)
    np.testing.assert_array_equal(blind.object_pose("cube").position, before)


def test_object_mass_and_friction_vary_within_the_levels_spread(robot):
    mass0 = robot.model.body_mass.copy()
    factors = vary_objects(robot, LEVELS["hard"], cell_rng(3))
    assert set(factors) == set(robot.free_objects)
    for f in factors.values():
        assert 0.5 <= f["mass"] <= 1.5 and 0.6 <= f["friction"] <= 1.4
    assert not np.array_equal(mass0, robot.model.body_mass)
    assert factors == vary_objects(SimRobot(task="pick_place", seed=0), LEVELS["hard"], cell_rng(3))


def test_unknown_levels_and_frames_are_refused_by_name(robot):
    with pytest.raises(ExecutionError, match="'shaky'.*none, realistic, hard"):
        cell_model("shaky")
    with pytest.raises(ExecutionError, match="unknown object.*mug"):
        TrackedRobot(robot, LEVELS["none"], cell_rng(0), {"mug": np.array([1.0, 0, 0, 0])})


def test_cli_refuses_an_unknown_level(capsys):
    from cobt.cli import main

    with pytest.raises(SystemExit):
        main(["run", "p", "--perturb", "shaky"])
    assert "invalid choice: 'shaky'" in capsys.readouterr().err


def test_a_skill_runs_through_a_realistic_cell(synthetic_skill):
    from cobt.sim.trial import run_trial

    r = run_trial(synthetic_skill, "pick_place", 7, cell="realistic")
    assert r.success, r.reason


def test_level_none_places_the_objects_where_it_always_has():
    from cobt.sim import tasks

    assert LEVELS["none"].start_area == tasks.WORKSPACE
    placed = tasks.sample_placements("pick_place", np.random.default_rng(0))
    # The placements of this seed before the cell's start areas existed.
    np.testing.assert_allclose(
        placed["cube"], (0.5047846749285818, -0.18417062898890377, 0.32805582735329764)
    )
    np.testing.assert_allclose(
        placed["tray"], (0.2663894095744779, -0.38677789157717674, 0.4322366297679682)
    )
    assert object_sizes("pick_place", LEVELS["none"], size_rng(0)) == {}


@pytest.mark.parametrize("level", ["realistic", "hard"])
def test_wider_levels_start_objects_beyond_the_workspace_and_its_yaws_but_within_reach(level):
    from cobt.sim import tasks
    from cobt.sim.trial import scene_placements

    area = LEVELS[level].start_area
    outside, turned = 0, 0
    for seed in range(40):
        for task in ("pick_place", "kitting", "drawer_pick_place"):
            rng = np.random.default_rng(seed)
            placed = scene_placements(task, rng, area)
            assert placed == scene_placements(task, np.random.default_rng(seed), area)
            for name, (x, y, yaw) in placed.items():
                if name != "cabinet":  # the cabinet keeps its region, only its yaw widens
                    assert area.x[0] <= x <= area.x[1] and area.y[0] <= y <= area.y[1]
                    assert np.hypot(x, y) <= tasks.REACH + 1e-9
                    outside += not (
                        tasks.WORKSPACE_X[0] <= x <= tasks.WORKSPACE_X[1]
                        and tasks.WORKSPACE_Y[0] <= y <= tasks.WORKSPACE_Y[1]
                    )
                assert abs(yaw) <= area.max_yaw
                turned += abs(yaw) > tasks.MAX_YAW
    assert outside > 10 and turned > 30, (outside, turned)


def test_a_cell_scales_the_carried_objects_geoms_and_nothing_else():
    import mujoco

    from cobt.sim import model as mdl

    big = SimRobot(task="pick_place", seed=0, sizes={"cube": 1.1})
    plain = SimRobot(task="pick_place", seed=0)
    for name, factor in (("cube", 1.1), ("tray_base", 1.0), ("tray_wall_px", 1.0)):
        g = mujoco.mj_name2id(big.model, mujoco.mjtObj.mjOBJ_GEOM, name)
        np.testing.assert_allclose(big.model.geom_size[g], plain.model.geom_size[g] * factor)
    assert big.object_pose("cube").position[2] == pytest.approx(1.1 * mdl.CUBE_HALF)
    big.step(200)  # it rests on the table where it was put
    assert big.object_pose("cube").position[2] == pytest.approx(1.1 * mdl.CUBE_HALF, abs=3e-4)


def test_size_draws_follow_the_level_the_seed_and_the_fit_of_the_insert():
    sizes = [
        object_sizes("pick_place", LEVELS["realistic"], size_rng(s))["cube"] for s in range(50)
    ]
    assert all(0.95 <= f <= 1.05 for f in sizes) and np.std(sizes) > 0.02
    assert sizes[7] == object_sizes("pick_place", LEVELS["realistic"], size_rng(7))["cube"]
    kit = object_sizes("kitting", LEVELS["hard"], size_rng(1))
    assert set(kit) == {"cube", "cylinder", "block"}
    pegs = [object_sizes("insert", LEVELS["hard"], size_rng(s))["peg"] for s in range(50)]
    assert max(pegs) * 0.035 <= 0.038 + 1e-9 and min(pegs) < 0.9  # still fits its 40 mm hole


def test_a_larger_cube_resting_in_the_tray_passes_and_the_nominal_height_would_not():
    from cobt.geometry import Pose
    from cobt.sim import model as mdl
    from cobt.sim import tasks

    robot = SimRobot(task="pick_place", seed=0, sizes={"cube": 1.4})
    tray = robot.object_pose("tray")
    tasks.set_free_pose(robot, "cube", tray.compose(Pose.of([0, 0, 1.4 * mdl.CUBE_HALF + 0.001])))
    tasks.settled_poses(robot, 0.5)
    ok, why = tasks.success(robot, "pick_place")
    assert ok, why
    in_tray = robot.object_pose("cube").relative_to(robot.object_pose("tray")).position
    assert abs(in_tray[2] - mdl.CUBE_HALF) > tasks.FLOOR_TOLERANCE


def test_a_start_with_objects_inside_each_other_is_found():
    from cobt.sim.trial import start_overlap

    apart = SimRobot(task="pick_place", seed=0, sizes={"cube": 1.05})
    assert start_overlap(apart) is None
    x, y, _ = apart.object_pose("tray").position
    clash = SimRobot(task="pick_place", placements={"cube": (x + 0.085, y, 0.0)}, seed=0)
    assert "cube and tray overlap" in start_overlap(clash)


def test_a_scaled_cup_holds_its_balls_and_the_bowl_counts_none_of_them():
    from cobt.geometry import Pose
    from cobt.sim.scenes.pouring import CUP_HALF, N_BALLS, ball_body, balls_in_bowl
    from cobt.sim.trial import start_overlap

    for factor in (0.85, 1.15):
        robot = SimRobot(task="pouring", seed=0, sizes={"cup": factor})
        assert start_overlap(robot) is None
        robot.step(250)
        cup = robot.object_pose("cup")
        for k in range(N_BALLS):
            ball = Pose.of(robot.data.xpos[robot.model.body(ball_body("cup", k)).id])
            assert np.max(np.abs(ball.relative_to(cup).position[:2])) < CUP_HALF * factor
        assert balls_in_bowl(robot) == 0


def test_sizes_for_objects_the_scene_lacks_or_below_zero_are_refused_by_name():
    from cobt.errors import SimulationError

    with pytest.raises(SimulationError, match="unknown objects.*mug.*cube, tray"):
        SimRobot(task="pick_place", sizes={"mug": 1.1})
    with pytest.raises(SimulationError, match="cannot scale object 'cube' by -1"):
        SimRobot(task="pick_place", sizes={"cube": -1.0})


def test_varying_the_objects_keeps_the_arm_at_home_and_the_objects_where_they_were_placed():
    robot = SimRobot(task="pick_place", placements={"cube": (0.3, 0.1, 0.2)}, seed=0)
    q, cube = robot.joint_positions(), robot.object_pose("cube").position.copy()
    vary_objects(robot, LEVELS["realistic"], cell_rng(0))
    np.testing.assert_allclose(robot.joint_positions(), q)
    np.testing.assert_allclose(robot.object_pose("cube").position, cube)
