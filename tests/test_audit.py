"""The evaluation audits itself (design §10): a reactive trial whose planned moves did not happen
fails, and a physics fault is its own kind of failure, never a timeout."""

import numpy as np

from cobt.sim.reactive import ReactiveHarness
from cobt.sim.robot import SimRobot
from cobt.sim.trial import MISSED_MOVE, physics_fault, run_trial


def test_a_reactive_trial_whose_move_never_happened_fails_and_says_which(synthetic_skill):
    # The move is due at 500 % of the reach's duration: the reach ends long before.
    harness = ReactiveHarness(synthetic_skill, "pick_place", 7, moves=[("reach", "target", 5.0)])
    r = run_trial(synthetic_skill, "pick_place", 7, perturb=harness)
    assert not r.success and r.failure == MISSED_MOVE, r.reason
    assert "target during reach at 500% (never due)" in r.reason
    assert "cube resting in the tray" in r.reason  # the task itself was done


def test_a_reactive_trial_with_its_moves_made_lists_them(synthetic_skill):
    harness = ReactiveHarness(synthetic_skill, "pick_place", 7)
    r = run_trial(synthetic_skill, "pick_place", 7, perturb=harness)
    assert r.success, r.reason
    assert r.moves and not harness.missed()


def test_an_object_thrown_or_fallen_off_the_table_is_a_physics_fault():
    robot = SimRobot(task="pick_place", seed=0)
    assert physics_fault(robot) is None
    body = robot.model.body("cube")
    dof = robot.model.jnt_dofadr[body.jntadr[0]]
    robot.data.qvel[dof : dof + 3] = [4.0, 0.0, 0.0]
    assert "cube moves at 4.0 m/s" in physics_fault(robot)
    robot.data.qvel[dof : dof + 6] = 0.0
    adr = robot.model.jnt_qposadr[body.jntadr[0]]
    robot.data.qpos[adr : adr + 3] = [1.5, 0.0, -0.5]
    robot.step(1)
    assert "cube fell off the table" in physics_fault(robot)
    assert np.isfinite(robot.data.qpos).all()


def test_an_arm_that_falls_behind_its_command_at_a_joint_limit_is_named():
    from cobt.geometry import Pose
    from cobt.sim.trial import LagWatch

    robot = SimRobot("pick_place")
    watch = LagWatch(robot)
    watch(robot)
    assert watch.reason() == ""  # at rest on its command
    here = robot.ee_pose()
    robot.command(Pose(here.position + [0.0, 0.3, 0.0], here.quaternion))
    robot.step(10)
    watch(robot)
    assert watch.at is not None and watch.limited == ()
    assert "cm behind its command" in watch.reason() and "limit" not in watch.reason()
    # the same lag with the last wrist joint turned as far as it goes
    wrist = robot.model.joint("wrist_3").id
    robot.data.qpos[robot.model.jnt_qposadr[wrist]] = robot.model.jnt_range[wrist][1] - 0.01
    watch.lag = 0.0
    watch(robot)
    assert watch.limited == ("wrist_3",) and "wrist_3 at its limit" in watch.reason()


def _sweep_through_the_cylinder(target: str):
    """The hand swept low through kitting's cylinder (default layout: at (0.55, 0.12) m) with a
    KnockWatch on it, ``target`` the object the stand-in skill handles; the watch."""
    from types import SimpleNamespace

    from cobt.geometry import Pose
    from cobt.sim.trial import KnockWatch

    robot = SimRobot(task="kitting", seed=0)
    skill = SimpleNamespace(
        target=target, goal="kit_tray", grounder=SimpleNamespace(gripper_threshold=0.25)
    )
    watch = KnockWatch(robot, [skill], composite=False)
    down = robot.ee_pose().quaternion
    for where in ([0.55, 0.02, 0.06], [0.55, 0.02, 0.035], [0.55, 0.25, 0.035]):
        robot.command(Pose.of(where, down), 0.0)
        for _ in range(60):
            robot.step(5)
            watch(robot, None)
    return watch


def test_the_hand_knocking_a_piece_it_is_not_handling_is_noticed():
    # Seed 2026, trial 2026012: a finger of the hand carrying the cube tipped the cylinder over;
    # the trial ended as a "wrong final state" (earlier: the cylinder flew off, a physics fault).
    watch = _sweep_through_the_cylinder("cube")
    assert watch.first is not None and watch.first[2] == "cylinder", watch.first
    assert "hit the cylinder at t=" in watch.describe()
    assert _sweep_through_the_cylinder("cylinder").first is None  # handled, not knocked


def test_a_kit_tray_with_no_room_to_leave_its_piece_behind_is_moved_with_it(synthetic_skill):
    # Seed 2's layout leaves no spot for the tray 7.5 cm clear of all three pieces once the cube
    # lies in it (a grid search over the workspace finds none); a reactive move then carries the
    # cube along rather than being missed.
    from cobt.geometry import Pose
    from cobt.sim import tasks
    from cobt.sim.scenes import kitting
    from cobt.sim.trial import scene_placements

    layout = scene_placements("kitting", np.random.default_rng(2), tasks.WORKSPACE)
    robot = SimRobot("kitting", placements=layout)
    tray = robot.object_pose(kitting.TRAY)
    floor = kitting.KIT_TRAY_BASE + kitting.PIECE_HALF_HEIGHT["cube"] + 0.001
    tasks.set_free_pose(robot, "cube", Pose.of(tray.position + [0, 0, floor], tray.quaternion))
    tasks.settled_poses(robot, 0.5)
    assert robot.resting_on(kitting.TRAY) == ("cube",)
    in_tray = robot.object_pose("cube").relative_to(robot.object_pose(kitting.TRAY))
    harness = ReactiveHarness(
        synthetic_skill, "kitting", 2, moves=(), layout_ok=kitting.layout_ok, composite=True
    )
    harness._jump_sampled(robot, kitting.TRAY)
    assert len(harness.log) == 1 and "with the cube in it" in harness.log[0], harness.log
    moved = robot.object_pose(kitting.TRAY)
    assert np.linalg.norm(moved.position[:2] - tray.position[:2]) >= 0.08
    after = robot.object_pose("cube").relative_to(moved)
    assert np.allclose(after.position, in_tray.position, atol=1e-9)
