"""Novice demonstrations (design §5, §10): the scripted novice's mistakes are found in the learned
skill, and ``learn --repair`` turns its conflicts into a conflict-free skill."""

from __future__ import annotations

import numpy as np
import pytest
from synthetic import PICK_PLACE_TABLE

from cobt import pipeline
from cobt.conditions import derive_conditions, parse_states, propose_repairs
from cobt.demonstration import Demonstration, from_arrays, gripper_events
from cobt.sim.recorder import record

PICK_PLACE = (
    "(_,_,not_near) (_,_,near) (close,_,near) (close,on_goal,near) (open,on_goal,near)"
    " (open,on_goal,not_near)"
)


def _inside(action: int, samples: str) -> list[list]:
    inside = [[] for _ in range(5)]
    inside[action - 1] = parse_states(samples, at_least=0)
    return inside


# --- the logic: a retry inside one action ---------------------------------------------------


def test_a_regrasp_inside_one_pause_is_a_flip_that_the_repair_accepts() -> None:
    states = parse_states(PICK_PLACE)
    inside = _inside(2, "(close,_,near) (open,_,near) (close,_,near)")
    (flip,) = derive_conditions(states, inside=inside).conflicts
    assert (flip.kind, flip.actions, flip.variables) == ("flip_inside", (2,), ("g",))
    (repair,) = propose_repairs(states, inside=inside)
    assert (repair.merges, repair.drops, repair.cost) == ((), (), 0)
    assert repair.accepted == (flip,)
    assert repair.conditions.conflicts == ()
    assert [(a.pre, a.eff) for a in repair.conditions.actions] == PICK_PLACE_TABLE
    assert repair.text == (
        "run action 2 as one motion to g=close, leaving out the retry of g inside it"
    )


def test_a_regrasp_after_a_merged_reach_and_grasp_is_a_retry_of_the_grasp() -> None:
    # Reach and grasp were one motion; the re-grasp in the pause that follows falls inside the
    # transport, before the cube moves: it retries the grasp's g=close.
    states = parse_states(
        "(_,_,not_near) (close,_,near) (close,on_goal,near) (open,on_goal,near)"
        " (open,on_goal,not_near)"
    )
    inside = [[] for _ in range(4)]
    inside[1] = parse_states("(open,_,near) (close,_,near) (close,near,near)", at_least=0)
    (repair,) = propose_repairs(states, inside=inside)
    assert [(c.kind, c.actions) for c in repair.accepted] == [("flip_inside", (2,))]
    assert repair.conditions.conflicts == ()
    # The same flip after the cube has started to move is no retry: it stays a conflict.
    inside[1] = parse_states("(close,near,near) (open,near,near) (close,near,near)", at_least=0)
    assert propose_repairs(states, inside=inside) == ()


def test_a_flip_that_undoes_the_action_is_no_retry_and_is_not_repaired() -> None:
    # The gripper closes and opens again inside the release: the action ends where the flip
    # started, so replaying it once would not do what the demonstration did.
    states = parse_states(PICK_PLACE)
    inside = _inside(4, "(open,on_goal,near) (close,on_goal,near)")
    kinds = [c.kind for c in derive_conditions(states, inside=inside).conflicts]
    assert kinds == ["flip_inside"]
    assert propose_repairs(states, inside=inside) == ()


def test_a_flip_of_a_variable_the_action_does_not_change_stays_a_conflict() -> None:
    # The end effector leaves the cube and comes back during the transport (e near → near).
    states = parse_states(PICK_PLACE)
    inside = _inside(3, "(close,_,not_near) (close,_,near)")
    assert propose_repairs(states, inside=inside) == ()


# --- the recorded novice --------------------------------------------------------------------


def _demo(seed: int) -> tuple[tuple[str, ...], Demonstration]:
    rec = record("pick_place", seed=seed, novice=True)
    return rec.mistakes, from_arrays(
        rec.t, rec.ee, rec.gripper, rec.objects, source=f"novice:{seed}"
    )


@pytest.fixture(scope="module")
def regrasp() -> tuple[tuple[str, ...], Demonstration]:
    return _demo(11)


@pytest.fixture(scope="module")
def merged_and_sloppy() -> tuple[tuple[str, ...], Demonstration]:
    return _demo(15)


def test_a_novice_regrasp_is_reported_and_repaired_into_the_pick_and_place_skill(regrasp) -> None:
    mistakes, demo = regrasp
    assert mistakes == ("regrasp",)
    learned = pipeline.learn(demo, "novice")
    assert [(c.kind, c.actions, c.variables) for c in learned.conflicts] == [
        ("flip_inside", (2,), ("g",))
    ]
    repaired = pipeline.learn(demo, "novice", repair=True)
    assert repaired.conflicts == ()
    assert [(a.pre, a.eff) for a in repaired.actions] == PICK_PLACE_TABLE
    (applied,) = repaired.repairs
    assert [c.kind for c in applied.accepted] == ["flip_inside"]
    grasp = repaired.actions[1].primitive
    assert (grasp.gripper_before, grasp.gripper_after) == (0.0, 1.0)  # one close, no re-grasp


def test_a_novice_reaching_and_grasping_in_one_move_gives_one_action_for_both(merged_and_sloppy):
    mistakes, demo = merged_and_sloppy
    assert "merged_grasp" in mistakes
    skill = pipeline.learn(demo, "novice")
    assert skill.conflicts == ()
    first = skill.actions[0]
    assert (first.pre, first.eff) == ({"e": "not_near"}, {"g": "close", "e": "near"})
    # The gripper closes while the arm still moves: no rest around the close command.
    speed = np.linalg.norm(np.diff(demo.ee_positions, axis=0), axis=1) / np.diff(demo.t)
    closing = int(np.argmax(np.diff(demo.gripper) > 1e-3))
    window = slice(closing - 25, closing + 25)  # ±50 ms
    assert np.median(speed[window]) > 0.02


def test_a_sloppy_retreat_nudges_the_cube_after_the_release(merged_and_sloppy) -> None:
    mistakes, demo = merged_and_sloppy
    assert "sloppy_retreat" in mistakes
    cube = demo.object("cube").positions[:, :2]
    events = gripper_events(demo.gripper)
    assert events.values[-1] == "open"
    released = int(events.indices[-1]) + 100  # 0.2 s: the fingers have let go
    moved = np.linalg.norm(cube[-500:].mean(axis=0) - cube[released : released + 50].mean(axis=0))
    assert moved > 0.004
    skill = pipeline.learn(demo, "novice")
    assert skill.states[-1].e == "near"  # the hand stays near the cube: no retreat
    assert skill.conflicts == ()
