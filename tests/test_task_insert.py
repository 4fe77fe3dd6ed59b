"""The insert task: its scene and success check, its demonstrator, and record → learn → run."""

import mujoco
import numpy as np
import pytest
from synthetic import NEAR_GOAL_STATES

from cobt import pipeline
from cobt.demonstration import from_arrays
from cobt.segmentation import segment
from cobt.sim.recorder import record
from cobt.sim.robot import SimRobot
from cobt.sim.scenes import insert
from cobt.sim.tables import SIX_ACTIONS
from cobt.sim.tasks import get_task, success
from cobt.sim.trial import run_trial

INSERT_TABLE = SIX_ACTIONS


def _put_peg(robot: SimRobot, in_slot) -> None:
    """Set the peg down at ``in_slot`` (m, slot frame), upright, and let it settle for 1 s."""
    slot = robot.object_pose("slot")
    robot.data.joint("peg").qpos[:3] = slot.position + np.asarray(in_slot, float)
    robot.data.joint("peg").qpos[3:] = slot.quaternion
    mujoco.mj_forward(robot.model, robot.data)
    robot.step(500)


def test_the_scene_compiles_with_the_peg_on_the_table_and_the_slot_upright():
    robot = SimRobot("insert")
    spec = get_task("insert")
    assert (spec.target, spec.goal) == ("peg", "slot")
    layout = spec.layout()
    assert layout["peg"][1] - layout["slot"][1] == pytest.approx(0.4, abs=0.05)
    assert robot.object_pose("peg").position[2] == pytest.approx(insert.PEG_HALF, abs=1e-6)
    ok, why = success(robot, "insert")
    assert not ok and "outside the hole" in why


def test_a_peg_resting_in_the_hole_is_inserted():
    robot = SimRobot("insert")
    _put_peg(robot, (0.001, -0.001, insert.PEG_HALF + 0.002))
    ok, why = success(robot, "insert")
    assert ok, why
    in_slot = robot.object_pose("peg").relative_to(robot.object_pose("slot")).position
    assert in_slot[2] == pytest.approx(insert.PEG_HALF, abs=0.001)  # on the hole's floor


def test_a_peg_on_the_rim_or_on_the_table_is_not_inserted():
    robot = SimRobot("insert")
    # Off the hole's axis by more than the clearance, it sits on the rim.
    _put_peg(robot, (0.008, 0.0, insert.SLOT_DEPTH + insert.PEG_HALF + 0.002))
    ok, why = success(robot, "insert")
    assert not ok and "not inserted" in why
    robot.move_object("peg", 0.45, 0.1)
    robot.step(50)
    ok, why = success(robot, "insert")
    assert not ok and "outside the hole" in why


@pytest.fixture(scope="module")
def demonstration():
    rec = record("insert", seed=0)
    return rec, from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source="record:insert:0")


def _table(skill):
    return [(a.label, a.pre, a.eff) for a in skill.actions]


def test_a_recorded_insert_demonstration_gives_the_six_action_table(demonstration):
    rec, demo = demonstration
    assert 15.0 <= rec.duration <= 30.0
    skill = pipeline.learn(demo, "peg_into_slot")
    assert [str(s) for s in skill.states] == NEAR_GOAL_STATES
    assert _table(skill) == INSERT_TABLE
    assert not skill.conflicts
    # The transport ends over the hole and the place starts after the hand rested there.
    transport, place = skill.actions[2], skill.actions[3]
    assert transport.primitive.relative_object == place.primitive.relative_object == "slot"


def test_another_seed_gives_the_same_table():
    rec = record("insert", seed=3)
    demo = from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source="record:insert:3")
    skill = pipeline.learn(demo, "peg_into_slot")
    assert _table(skill) == INSERT_TABLE, [str(s) for s in skill.states]


def test_record_learn_run_inserts_the_peg_from_new_start_poses(demonstration):
    _, demo = demonstration
    skill = pipeline.learn(demo, "peg_into_slot")
    r = run_trial(skill, "insert", 7, reverse=True)
    assert r.success, r.reason


def test_a_demonstrator_who_slows_over_the_hole_without_stopping_gives_the_six_action_table():
    rec = record("insert", seed=0, style="continuous")
    demo = from_arrays(rec.t, rec.ee, rec.gripper, rec.objects, source="record:insert:0:cont")
    seg = segment(demo)
    assert seg.slow_downs_  # the slow phase over the hole, not a rest, splits transport and place
    skill = pipeline.learn(demo, "peg_into_slot")
    assert _table(skill) == INSERT_TABLE, [str(s) for s in skill.states]
