"""Repairs at learn time (``cobt learn --repair``): the smallest repair the logic proposes is
applied to a conflicted demonstration, the conditions and primitives are derived again over the
repaired boundaries, and the stored skill records what was done and why."""

from __future__ import annotations

import json

import numpy as np
import pytest
from synthetic import DOWN, PICK_PLACE_TABLE, _min_jerk, pick_place

from cobt import pipeline
from cobt.cli import main
from cobt.conditions import parse_states, propose_repairs
from cobt.demonstration import Demonstration, from_arrays
from cobt.knowledge_base import KnowledgeBase


def regrasp(hz: float = 500.0) -> Demonstration:
    """A novice's pick-and-place: the gripper closes on the cube, the arm lifts a little, the
    gripper opens (the grasp felt wrong), the arm goes down and the gripper closes again; then
    transport, release, retreat. Each gripper event happens in its own pause."""
    cube0, tray = np.array([0.45, -0.2, 0.02]), np.array([0.5, 0.2, 0.005])
    home, place, up = np.array([0.35, 0.0, 0.30]), tray + [0, 0, 0.025], cube0 + [0, 0, 0.02]
    ee, grip = [], []

    def hold(p, seconds, g0, g1=None):
        n = int(seconds * hz)
        ee.append(np.repeat(np.asarray(p)[None], n, axis=0))
        ramp = np.clip((np.arange(n) - 0.3 * n) / (0.3 * hz), 0, 1)
        grip.append(np.full(n, g0) if g1 is None else g0 + (g1 - g0) * ramp)

    def move(a, b, seconds, g, lift=0.0):
        n = int(seconds * hz)
        s = _min_jerk(n)[:, None]
        p = a + (np.asarray(b) - a) * s
        p[:, 2] += lift * np.sin(np.pi * s[:, 0])
        ee.append(p)
        grip.append(np.full(n, g))

    hold(home, 1.0, 0.0)
    move(home, cube0, 2.5, 0.0)
    hold(cube0, 1.5, 0.0, 0.5)
    move(cube0, up, 1.0, 0.5)
    hold(up, 1.5, 0.5, 0.0)
    move(up, cube0, 1.0, 0.0)
    hold(cube0, 1.5, 0.0, 0.5)
    move(cube0, place, 3.0, 0.5, lift=0.15)
    hold(place, 1.5, 0.5, 0.0)
    move(place, place + [0, 0, 0.15], 1.5, 0.0)
    hold(place + [0, 0, 0.15], 1.0, 0.0)
    ee_p, g = np.vstack(ee), np.concatenate(grip)
    n = len(ee_p)
    # The cube rides with the closed gripper and stays where the gripper lets it go.
    held = g > 0.45
    cube = np.empty((n, 3))
    position = cube0.copy()
    for i in range(n):
        if held[i]:
            position = ee_p[i]
        cube[i] = position
    identity = np.repeat([[1.0, 0, 0, 0]], n, axis=0)
    return from_arrays(
        np.arange(n) / hz,
        np.hstack([ee_p, np.repeat(DOWN[None], n, axis=0)]),
        g,
        {
            "cube": np.hstack([cube, identity]),
            "tray": np.hstack([np.repeat(tray[None], n, axis=0), identity]),
        },
        source="synthetic:regrasp",
    )


@pytest.fixture(scope="module")
def demo() -> Demonstration:
    return regrasp()


@pytest.fixture(scope="module")
def repaired(demo):
    return pipeline.learn(demo, "regrasp", repair=True)


def test_without_repair_the_regrasp_is_learned_with_its_livelocks(demo) -> None:
    skill = pipeline.learn(demo, "regrasp")
    assert len(skill.actions) == 7
    assert [(c.kind, c.actions) for c in skill.conflicts] == [
        ("livelock", (2, 3)),
        ("livelock", (3, 4)),
    ]
    assert skill.repairs == ()


def test_the_repaired_regrasp_is_the_pick_and_place_skill_without_conflicts(repaired) -> None:
    assert [(a.pre, a.eff) for a in repaired.actions] == PICK_PLACE_TABLE
    assert [a.label for a in repaired.actions] == [
        "reach",
        "grasp",
        "transport",
        "release",
        "retreat",
    ]
    assert repaired.conflicts == ()


def test_the_repair_records_what_it_merged_and_the_conflicts_it_removed(demo, repaired) -> None:
    before = pipeline.learn(demo, "regrasp")
    (record,) = repaired.repairs
    assert record.boundaries_before == before.boundaries
    assert record.merged == before.boundaries[2:4]
    assert record.merged_times == before.times[2:4]
    assert record.drops == ()
    assert record.cost == 2
    assert record.conflicts == before.conflicts
    assert record.text == "merge actions 2, 3 and 4 into one"
    (flip,) = record.accepted
    assert (flip.kind, flip.actions, flip.variables) == ("flip_inside", (2,), ("g",))


def test_conditions_and_primitives_are_derived_over_the_repaired_boundaries(repaired) -> None:
    kept = repaired.boundaries
    assert len(kept) == 6 and set(kept) == set(repaired.repairs[0].boundaries_before) - set(
        repaired.repairs[0].merged
    )
    for a in repaired.actions:
        assert (a.start, a.end) == (kept[a.index - 1], kept[a.index])
        assert (a.t_start, a.t_end) == (repaired.times[a.index - 1], repaired.times[a.index])
    grasp = repaired.actions[1].primitive
    assert grasp.gripper_after > grasp.gripper_before  # one grasp: the gripper ends closed
    assert len(repaired.measurements.ee_target) == len(kept)
    # The facts are those of the repaired demonstration: they give its conditions again.
    assert repaired.facts.count("boundary(") == len(kept)


def test_a_conflict_free_demonstration_is_not_repaired(synthetic_skill) -> None:
    again = pipeline.learn(pick_place(seed=0), "cube_to_tray", repair=True)
    assert again.repairs == ()
    assert again.boundaries == synthetic_skill.boundaries


def test_the_repair_is_stored_and_loads_back(repaired, tmp_path) -> None:
    kb = KnowledgeBase(tmp_path)
    kb.save(repaired)
    record = json.loads((kb.path("regrasp") / "skill.json").read_text())
    assert record["repairs"][0]["merged"] == list(repaired.repairs[0].merged)
    assert record["repairs"][0]["conflicts"][0]["kind"] == "livelock"
    back = kb.load("regrasp")
    assert back.repairs == repaired.repairs
    assert back.measurements == repaired.measurements


def test_a_skill_json_without_repairs_or_measurements_loads(synthetic_skill, tmp_path) -> None:
    kb = KnowledgeBase(tmp_path)
    kb.save(synthetic_skill)
    path = kb.path("cube_to_tray") / "skill.json"
    record = json.loads(path.read_text())
    del record["measurements"]
    path.write_text(json.dumps(record))
    back = kb.load("cube_to_tray")
    assert back.measurements is None and back.repairs == ()


def test_a_flip_that_was_inside_one_part_already_stays_a_conflict() -> None:
    states = parse_states(
        "(_,_,not_near) (_,_,near) (close,_,near) (open,_,near) (close,_,near) (close,on_goal,near)"
        " (open,on_goal,near) (open,on_goal,not_near)"
    )
    inside = [[]] * 7
    inside[2] = parse_states("(close,_,not_near) (close,_,near) (close,_,not_near)", at_least=0)
    merged = propose_repairs(states, inside=inside)[0]
    assert merged.merges == (2, 3)
    # e flipped inside action 3 before the merge: still a conflict; the g flip made by the merge
    # is accepted.
    assert [(c.kind, c.variables) for c in merged.conditions.conflicts] == [("flip_inside", ("e",))]
    assert [(c.kind, c.variables) for c in merged.accepted] == [("flip_inside", ("g",))]


def test_learn_repair_on_the_command_line_prints_and_stores_the_repair(demo, tmp_path, capsys):
    csv = tmp_path / "regrasp.csv"
    demo.write_csv(csv)
    kb = tmp_path / "kb"
    assert main(["learn", str(csv), "--name", "novice", "--kb", str(kb)]) == 0
    out = capsys.readouterr().out
    assert "2 conflict(s)" in out and "repaired" not in out
    assert main(["learn", str(csv), "--name", "novice", "--kb", str(kb), "--repair"]) == 0
    out = capsys.readouterr().out
    assert "repaired when learned (cost 2): merge actions 2, 3 and 4 into one" in out
    assert "because the demonstration as segmented had 2 conflict(s)" in out
    assert "conflict(s): `cobt run` refuses" not in out
    assert KnowledgeBase(kb).load("novice").repairs[0].cost == 2
    assert main(["learn", str(csv), "--name", "j", "--kb", str(kb), "--repair", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["repairs"][0]["text"] == "merge actions 2, 3 and 4 into one"
    assert summary["conflicts"] == []
