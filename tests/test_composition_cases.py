"""Named cases for logic/composition.lp, run with clintest: facts in, shown atoms checked."""

from __future__ import annotations

from dataclasses import dataclass

import pytest
from clintest.assertion import And as AllOf
from clintest.assertion import Assertion, Contains, Not
from clintest.quantifier import All
from clintest.solver import Clingo
from clintest.test import Assert

from cobt import asp


def skill(name: str, target: str, goal: str, objects=(), relative=()) -> str:
    """The knowledge-base facts of one skill: what composition.lp reads of it."""
    atoms = [f"skill({name}).", f"target({name},{target}).", f"goal({name},{goal})."]
    atoms += [f"object({name},{o})." for o in (target, goal, *objects)]
    atoms += [f"relative_object({name},{a},{o})." for a, o in relative]
    return " ".join(atoms)


def scene(*objects: str, gaps: dict[tuple[str, str], int] | None = None, default_gap=200) -> str:
    """The scene objects in order and their distances (mm, both directions)."""
    atoms = [f"scene_object({o},{i})." for i, o in enumerate(objects, 1)]
    gaps = gaps or {}
    for a in objects:
        for b in objects:
            if a != b:
                atoms.append(
                    f"scene_distance({a},{b},{gaps.get((a, b), gaps.get((b, a), default_gap))})."
                )
    return " ".join(atoms + ["collision_distance(30)."])


PICK = skill("cube_to_tray", "cube", "tray", relative=((1, "cube"), (3, "tray")))
DRAWER = skill("open_drawer", "drawer", "cabinet", relative=((1, "drawer"), (3, "cabinet")))


@dataclass(frozen=True)
class Case:
    name: str
    facts: str
    assertion: Assertion


def _all(*atoms: str) -> Assertion:
    return AllOf(*(Contains(a) for a in atoms))


CASES = [
    Case(
        "the_memorised_goal_in_the_scene_is_the_reference",
        PICK + scene("cube", "tray"),
        _all(
            "match(cube_to_tray,cube)",
            "reference(cube_to_tray,tray,memorised_goal)",
            "position(cube_to_tray,1)",
        ),
    ),
    Case(
        "without_its_tray_the_cube_goes_in_the_drawer_after_the_drawer_opens",
        PICK + " " + DRAWER + scene("cabinet", "cube", "drawer", gaps={("cube", "drawer"): 135}),
        _all(
            "reference(cube_to_tray,drawer,nearest(135))",
            "before(open_drawer,cube_to_tray,reference_is_target(drawer))",
            "position(open_drawer,1)",
            "position(cube_to_tray,2)",
        ),
    ),
    Case(
        "an_object_in_no_demonstration_is_unknown",
        PICK + scene("cube", "tray", "vase"),
        Contains("unknown_object(vase)"),
    ),
    Case(
        "a_placed_object_no_skill_carries_has_no_skill",
        PICK + scene("cube", "tray", "mug") + " role(mug,place).",
        Contains("no_skill(mug)"),
    ),
    Case(
        "goals_closer_than_the_collision_distance_collide",
        PICK
        + " "
        + skill("peg_to_tray", "peg", "tray", relative=((3, "tray"),))
        + scene("cube", "peg", "tray", gaps={("cube", "peg"): 10}),
        Contains("collision(cube,peg,10)"),
    ),
    Case(
        "an_action_relative_to_an_absent_object_is_missing",
        skill("wipe", "duster", "board", relative=((3, "board"), (4, "stand")))
        + scene("duster", "board"),
        Contains("missing_object(wipe,4,stand)"),
    ),
    Case(
        "a_scene_without_any_target_places_nothing",
        PICK + scene("tray"),
        Contains("nothing_placed"),
    ),
    Case(
        "a_clean_scene_has_no_conflict",
        PICK + scene("cube", "tray"),
        AllOf(
            *(
                Not(Contains(a))
                for a in ("nothing_placed", "unknown_object(tray)", "unknown_object(cube)")
            )
        ),
    ),
]


@pytest.mark.parametrize("case", CASES, ids=lambda c: c.name)
def test_composition_lp(case: Case) -> None:
    solver = Clingo(["0"], case.facts, [str(asp.LOGIC / "composition.lp")])
    test = Assert(All(), case.assertion)
    solver.solve(test)
    test.assert_()
