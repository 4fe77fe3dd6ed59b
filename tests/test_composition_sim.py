"""Composition against the simulator: the kitting and drawer pick-and-place goal arrangements,
their trial layouts, and the plans composition makes for them (seeded, physics of 1 s each)."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from cobt.cli import main
from cobt.composition import SkillSummary, load_scene, plan
from cobt.errors import SimulationError
from cobt.geometry import Pose
from cobt.grounding import Grounder, Roles
from cobt.sim import tasks
from cobt.sim.evaluation import COMPOSITE_EVALUATIONS
from cobt.sim.robot import SimRobot
from cobt.sim.scenes import drawer_pick_place as dpp
from cobt.sim.scenes import kitting
from cobt.sim.tasks import goal_scene as capture_scene
from cobt.sim.trial import trial_verdict


def _pick_place_shaped(name, target, goal):
    return SkillSummary(
        name,
        target,
        goal,
        (target, goal),
        ((1, target), (2, target), (3, goal), (4, target), (5, target)),
    )


def test_the_captured_kit_has_each_piece_on_its_place_and_composes_one_skill_per_piece(
    tmp_path, capsys
):
    path = tmp_path / "kit.json"
    assert main(["scene", "capture", "kitting", "-o", str(path), "--seed", "3"]) == 0
    assert "captured the goal arrangement of kitting" in capsys.readouterr().out
    scene = load_scene(path)
    tray = scene.pose("kit_tray")
    for piece in kitting.PIECES:
        assert np.linalg.norm(scene.pose(piece).position - kitting.place_of(piece, tray)) < 0.005
    skills = [_pick_place_shaped(f"kit_{p}", p, "kit_tray") for p in kitting.PIECES]
    p = plan(scene, skills)
    assert p.conflicts == ()
    assert [(s.target, s.reference, s.reference_why) for s in p.steps] == [
        (piece, "kit_tray", "memorised_goal") for piece in kitting.PIECES
    ]


def test_in_the_captured_drawer_scene_the_cube_goes_relative_to_the_drawer_opened_first():
    scene = capture_scene("drawer_pick_place", seed=1)
    drawer_skill = SkillSummary(
        "open_drawer",
        "drawer",
        "cabinet",
        ("cabinet", "drawer"),
        ((1, "drawer"), (2, "drawer"), (3, "cabinet"), (4, "drawer"), (5, "drawer")),
    )
    p = plan(scene, [_pick_place_shaped("cube_to_tray", "cube", "tray"), drawer_skill])
    assert p.conflicts == ()
    assert [s.skill for s in p.steps] == ["open_drawer", "cube_to_tray"]
    assert p.steps[1].reference == "drawer" and p.steps[1].reference_why == "nearest"
    assert p.steps[1].after[0].why == "reference_is_target"


def test_the_arranged_scenes_pass_their_tasks_success_checks_once_the_hand_is_away():
    for task in ("kitting", "drawer_pick_place"):
        poses = tasks.goal_arrangement(task, np.random.default_rng(5))
        robot = SimRobot(task, seed=0)
        m, d = robot.model, robot.data
        for name in robot.free_objects:
            joint = m.body_jntadr[m.body(name).id]
            adr = m.jnt_qposadr[joint]
            d.qpos[adr : adr + 3] = poses[name].position
            d.qpos[adr + 3 : adr + 7] = poses[name].quaternion
        if task == "drawer_pick_place":
            local = poses["drawer"].relative_to(poses["cabinet"]).position
            d.qpos[m.jnt_qposadr[m.joint("drawer").id]] = dpp.dr.DRAWER_TRAVEL - local[0]
        robot.step(200)
        ok, why = tasks.success(robot, task)
        assert ok, f"{task}: {why}"


def test_an_empty_tray_is_not_a_kit():
    robot = SimRobot("kitting", seed=0)
    robot.step(50)
    ok, why = tasks.success(robot, "kitting")
    assert not ok and "cube is" in why and "from its place in the kit" in why


@pytest.mark.parametrize("task", ["kitting", "drawer_pick_place", "kit_block"])
def test_trial_layouts_keep_the_pieces_clear_of_the_tray_and_cabinet(task):
    rule = dpp.layout_ok if task == "drawer_pick_place" else kitting.layout_ok
    rng = np.random.default_rng(11)
    for _ in range(30):
        layout = tasks.sample_placements(task, rng)
        assert rule(layout)
        assert set(layout) == set(tasks.get_task(task).object_names)


def test_a_piece_inside_the_tray_outline_breaks_the_layout_rule():
    layout = {"kit_tray": (0.45, 0.0, 0.0), "cube": (0.45, 0.05, 0.0), "cylinder": (0.3, 0.3, 0.0)}
    assert not kitting.layout_ok(layout)
    assert kitting.layout_ok(layout, moved="cylinder")


def test_a_task_without_a_goal_arrangement_is_a_specific_error():
    with pytest.raises(
        SimulationError, match="'insert' has no goal arrangement; tasks with one:.*kitting"
    ):
        tasks.goal_arrangement("insert", np.random.default_rng(0))
    with pytest.raises(SimulationError, match="unknown task 'nowhere'"):
        capture_scene("nowhere")


def _drawer_scene_robot(cube_shift=(0.0, 0.0)):
    """The arranged drawer pick-and-place scene with the hand away; the cube moved by
    ``cube_shift`` (m, drawer frame) before it settles."""
    poses = tasks.goal_arrangement("drawer_pick_place", np.random.default_rng(5))
    robot = SimRobot("drawer_pick_place", seed=0)
    m, d = robot.model, robot.data
    local = poses["drawer"].relative_to(poses["cabinet"]).position
    d.qpos[m.jnt_qposadr[m.joint("drawer").id]] = dpp.dr.DRAWER_TRAVEL - local[0]
    shift = poses["drawer"].compose(Pose.of([*cube_shift, 0.0])).position - poses["drawer"].position
    for name in robot.free_objects:
        adr = m.jnt_qposadr[m.body_jntadr[m.body(name).id]]
        d.qpos[adr : adr + 3] = poses[name].position + (shift if name == "cube" else 0.0)
        d.qpos[adr + 3 : adr + 7] = poses[name].quaternion
    robot.step(200)
    return robot, poses


def test_drawer_pick_place_is_judged_by_the_cube_in_the_drawer_not_by_its_composed_spot():
    robot, poses = _drawer_scene_robot(cube_shift=(-0.035, 0.0))  # 3.5 cm nearer the handle
    place = Grounder(Roles("cube", "drawer"), poses["cube"].relative_to(poses["drawer"]), 0.05, 0.5)
    skills = [SimpleNamespace(target="cube", goal="drawer", grounder=place)]
    ok, why = trial_verdict(robot, skills, "drawer_pick_place", judge_task=True, judge_places=False)
    assert ok, why
    assert "not judged: cube is 3.5 cm from its place" in why
    ok, why = trial_verdict(robot, skills, "drawer_pick_place", judge_task=True, judge_places=True)
    assert not ok and "cube is 3.5 cm from its place" in why
    assert not COMPOSITE_EVALUATIONS["drawer_pick_place"].judge_places
    assert COMPOSITE_EVALUATIONS["kitting"].judge_places


def test_a_cube_against_the_drawers_front_panel_is_outside_its_interior():
    robot, _ = _drawer_scene_robot(cube_shift=(-0.08, 0.0))
    ok, why = tasks.success(robot, "drawer_pick_place")
    assert not ok and "outside the drawer's interior" in why
