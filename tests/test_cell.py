"""What a real cell brings (``--perturb``): a tracker that is noisy, late and drops frames, and
objects whose mass and friction differ from the demonstration's (cobt.sim.cell)."""

import numpy as np
import pytest

from cobt.errors import ExecutionError
from cobt.sim.cell import LEVELS, CellModel, TrackedRobot, cell_model, cell_rng, vary_objects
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
