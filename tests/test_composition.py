"""Composition (cobt.composition, logic/composition.lp, cobt.tree): goal scenes, the plan the
logic makes (matches, references, order, conflicts), goal adaptation, the stored composite and
the commands."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest

from cobt import composition as comp
from cobt.cli import main
from cobt.composition import (
    CompositionError,
    GoalScene,
    SceneError,
    SceneObject,
    SkillSummary,
    plan,
    scene_from_dict,
)
from cobt.geometry import Pose, quat_from_yaw
from cobt.knowledge_base import KnowledgeBase
from cobt.tree import build_composite_tree

# --- goal scenes ------------------------------------------------------------------------------


def _doc(**objects) -> dict:
    return {
        "format": "cobt-scene",
        "version": 1,
        "objects": objects
        or {
            "cube": {"position": [0.4, 0.1, 0.03], "quaternion": [1, 0, 0, 0]},
            "tray": {"position": [0.4, 0.0, 0.01], "quaternion": [1, 0, 0, 0]},
        },
    }


def test_a_valid_goal_scene_round_trips_through_its_json_document():
    scene = scene_from_dict(_doc(), "s.json")
    assert scene.object_names == ("cube", "tray")
    again = scene_from_dict(json.loads(json.dumps(comp.scene_to_dict(scene))))
    assert np.allclose(again.pose("cube").position, [0.4, 0.1, 0.03])
    assert again.object_names == scene.object_names


@pytest.mark.parametrize(
    ("change", "words"),
    [
        (lambda d: d.update(format="cobt-skill"), ['"format" is', "cobt-scene"]),
        (lambda d: d.update(version=2), ["version 2", "newer CoBT"]),
        (lambda d: d.update(version="1"), ['"version" is', "integer"]),
        (lambda d: d.update(objects={}), ['"objects" must be a non-empty']),
        (lambda d: d.update(colour="red"), ["unknown key", "'colour'"]),
        (
            lambda d: d["objects"].update({"9lives": d["objects"]["cube"]}),
            ["'9lives' is not valid"],
        ),
        (
            lambda d: d["objects"]["cube"].pop("quaternion"),
            ["object 'cube'", '"quaternion" is missing'],
        ),
        (
            lambda d: d["objects"]["cube"].update(position=[0.4, 0.1]),
            ["'cube'", "list of 3 numbers"],
        ),
        (
            lambda d: d["objects"]["cube"].update(position=[0.4, "a", 0.0]),
            ["element 1", "not a number"],
        ),
        (
            lambda d: d["objects"]["cube"].update(quaternion=[1, 1, 0, 0]),
            ["norm 1.4142", "unit quaternion"],
        ),
        (
            lambda d: d["objects"]["tray"].update(role="goal"),
            ["'tray'", "valid roles: place, reference"],
        ),
        (lambda d: d["objects"]["tray"].update(mass=1.0), ["'tray'", "unknown key", "'mass'"]),
    ],
)
def test_a_bad_goal_scene_is_an_error_naming_what_is_wrong(change, words):
    doc = _doc()
    change(doc)
    with pytest.raises(SceneError) as err:
        scene_from_dict(doc, "bad.json")
    assert "bad.json" in str(err.value)
    for w in words:
        assert w in str(err.value)


def test_a_goal_scene_file_with_a_duplicated_key_or_broken_json_is_refused(tmp_path):
    dup = tmp_path / "dup.json"
    dup.write_text('{"format": "cobt-scene", "version": 1, "objects": {"cube": {}, "cube": {}}}')
    with pytest.raises(SceneError, match="'cube' appears twice"):
        comp.load_scene(dup)
    broken = tmp_path / "broken.json"
    broken.write_text('{"format": ')
    with pytest.raises(SceneError, match="not valid JSON.*line 1"):
        comp.load_scene(broken)
    with pytest.raises(SceneError, match="cannot read goal scene"):
        comp.load_scene(tmp_path / "absent.json")


# --- the plan on constructed skills -----------------------------------------------------------


def _skill(name, target, goal, others=(), relative=None) -> SkillSummary:
    """A pick-and-place-shaped skill: actions 1, 2, 4, 5 relative to the target, 3 to the goal."""
    relative = relative or ((1, target), (2, target), (3, goal), (4, target), (5, target))
    return SkillSummary(name, target, goal, (target, goal, *others), tuple(relative))


def _scene(*objects) -> GoalScene:
    """Objects as (name, x, y, z[, role]), upright."""
    return GoalScene(
        tuple(SceneObject(o[0], Pose.of(o[1:4]), o[4] if len(o) > 4 else None) for o in objects),
        "test scene",
    )


KIT = [
    _skill("kit_cube", "cube", "kit_tray"),
    _skill("kit_cylinder", "cylinder", "kit_tray"),
    _skill("kit_block", "block", "kit_tray"),
]
KIT_SCENE = _scene(
    ("kit_tray", 0.45, 0.0, 0.01),
    ("block", 0.45, 0.09, 0.025),
    ("cube", 0.45, 0.0, 0.03),
    ("cylinder", 0.45, -0.09, 0.035),
)
DRAWER = _skill(
    "open_drawer",
    "drawer",
    "cabinet",
    relative=((1, "drawer"), (2, "drawer"), (3, "cabinet"), (4, "drawer")),
)
PICK_PLACE = _skill("cube_to_tray", "cube", "tray")
# The cube inside the opened drawer: 3 cm from the drawer's frame, 17 cm from the cabinet's.
DRAWER_SCENE = _scene(
    ("cube", 0.45, 0.0, 0.12), ("cabinet", 0.62, 0.0, 0.15), ("drawer", 0.45, 0.0, 0.09)
)


def test_kit_pieces_go_relative_to_their_memorised_tray_in_the_order_the_scene_lists_them():
    p = plan(KIT_SCENE, KIT)
    assert p.conflicts == ()
    assert [(s.skill, s.target, s.reference, s.reference_why) for s in p.steps] == [
        ("kit_block", "block", "kit_tray", "memorised_goal"),
        ("kit_cube", "cube", "kit_tray", "memorised_goal"),
        ("kit_cylinder", "cylinder", "kit_tray", "memorised_goal"),
    ]
    assert all(s.after == () and s.depth == 0 for s in p.steps)


def test_without_its_tray_the_cube_goes_relative_to_the_drawer_and_the_drawer_opens_first():
    p = plan(DRAWER_SCENE, [PICK_PLACE, DRAWER])
    assert p.conflicts == ()
    assert [s.skill for s in p.steps] == ["open_drawer", "cube_to_tray"]
    cube = p.steps[1]
    assert (cube.reference, cube.reference_why) == ("drawer", "nearest")
    assert cube.reference_distance_m == pytest.approx(0.03)
    assert cube.after == (comp.Dependency("open_drawer", "reference_is_target", "drawer"),)
    assert p.steps[0].reference == "cabinet" and p.steps[0].reference_why == "memorised_goal"


def test_the_papers_rule_runs_first_the_skill_whose_memorised_goal_is_the_borrowed_reference():
    # The cube's nearest object is the cabinet (the drawer is far): the drawer skill, whose
    # memorised goal is the cabinet, sets the cabinet up first.
    scene = _scene(
        ("cube", 0.45, 0.0, 0.12), ("cabinet", 0.47, 0.0, 0.15), ("drawer", 0.62, 0.0, 0.09)
    )
    p = plan(scene, [PICK_PLACE, DRAWER])
    assert [s.skill for s in p.steps] == ["open_drawer", "cube_to_tray"]
    assert (p.steps[1].reference, p.steps[1].after) == (
        "cabinet",
        (comp.Dependency("open_drawer", "goal_is_reference", "cabinet"),),
    )


def test_a_skill_whose_memorised_goal_is_in_the_scene_is_preferred_for_an_object():
    other = _skill("cube_to_box", "cube", "box")
    p = plan(KIT_SCENE, [other, *KIT])
    assert [s.skill for s in p.steps if s.target == "cube"] == ["kit_cube"]
    assert p.alternatives == (("cube_to_box", "cube"),)


def test_a_chain_of_references_orders_by_depth():
    # b on a, c on b: a, b, c whatever the scene's listing order.
    skills = [_skill("sa", "a", "table"), _skill("sb", "b", "ga"), _skill("sc", "c", "gb")]
    scene = _scene(
        ("c", 0.4, 0.0, 0.10),
        ("b", 0.4, 0.0, 0.06),
        ("a", 0.4, 0.0, 0.02),
        ("table", 0.4, 0.3, 0.0),
    )
    p = plan(scene, skills)
    assert p.conflicts == ()
    assert [(s.skill, s.reference, s.depth) for s in p.steps] == [
        ("sa", "table", 0),
        ("sb", "a", 1),
        ("sc", "b", 2),
    ]


def _kinds(p) -> dict[str, tuple[str, ...]]:
    return {c.kind: c.objects for c in p.conflicts}


def test_an_object_no_skill_knows_is_an_unknown_object_unless_it_is_a_reference():
    scene = _scene(
        *[(o.name, *o.pose.position) for o in KIT_SCENE.objects], ("banana", 0.3, 0.3, 0.02)
    )
    p = plan(scene, KIT)
    assert _kinds(p) == {"unknown_object": ("banana",)}
    assert "'banana' is in no skill's demonstration" in p.conflicts[0].message
    marked = _scene(
        *[(o.name, *o.pose.position) for o in KIT_SCENE.objects],
        ("banana", 0.3, 0.3, 0.02, "reference"),
    )
    assert plan(marked, KIT).conflicts == ()


def test_an_object_to_place_without_a_skill_is_no_skill_and_lists_what_the_skills_carry():
    scene = _scene(("kit_tray", 0.45, 0.0, 0.01, "place"), ("cube", 0.45, 0.0, 0.03))
    p = plan(scene, KIT)
    assert _kinds(p) == {"no_skill": ("kit_tray",)}
    assert "block, cube, cylinder" in p.conflicts[0].message


def test_goals_closer_than_the_collision_distance_collide():
    scene = _scene(
        ("kit_tray", 0.45, 0.0, 0.01), ("cube", 0.45, 0.0, 0.03), ("cylinder", 0.45, 0.02, 0.03)
    )
    p = plan(scene, KIT)
    assert _kinds(p) == {"collision": ("cube", "cylinder")}
    assert "20 mm apart, closer than 30 mm" in p.conflicts[0].message
    assert plan(scene, KIT, collision_distance_m=0.015).conflicts == ()


def test_two_goals_each_relative_to_the_other_are_circular():
    skills = [_skill("sa", "a", "ga"), _skill("sb", "b", "gb")]
    p = plan(_scene(("a", 0.4, 0.0, 0.02), ("b", 0.4, 0.1, 0.02)), skills)
    assert _kinds(p) == {"circular": ("a", "b")}
    assert "'sa' and 'sb' must each run before the other" in p.conflicts[0].message
    assert p.steps == ()


def test_a_goal_with_nothing_to_be_expressed_in_has_no_reference():
    p = plan(_scene(("cube", 0.4, 0.0, 0.02)), [PICK_PLACE])
    assert _kinds(p) == {"no_reference": ("cube",)}
    assert "memorised goal object 'tray' is not in the scene" in p.conflicts[0].message


def test_an_action_relative_to_an_object_the_scene_lacks_is_a_missing_object():
    skill = _skill(
        "wipe",
        "duster",
        "board",
        others=("marker",),
        relative=((1, "duster"), (2, "marker"), (3, "board")),
    )
    p = plan(_scene(("duster", 0.4, 0.0, 0.02), ("board", 0.5, 0.0, 0.01)), [skill])
    assert _kinds(p) == {"missing_object": ("marker",)}
    assert "action 2 of skill 'wipe' moves relative to 'marker'" in p.conflicts[0].message


def test_a_scene_that_places_nothing_says_so():
    p = plan(_scene(("kit_tray", 0.45, 0.0, 0.01)), KIT)
    assert _kinds(p) == {"nothing_placed": ("kit_tray",)}


def test_composition_of_a_20_object_scene_against_200_skills_gives_one_step_per_object():
    skills = [_skill(f"s{i:03d}", f"piece{i % 100}", f"tray{i % 2}") for i in range(200)]
    objects = [(f"tray{k}", 0.3 + 0.1 * k, -0.35, 0.01) for k in range(2)]
    objects += [(f"piece{i}", 0.3 + 0.02 * i, 0.3 - 0.03 * i, 0.03) for i in range(18)]
    p = plan(_scene(*objects), skills)
    assert p.conflicts == ()
    assert len(p.steps) == 18
    assert {s.reference for s in p.steps} == {"tray0", "tray1"}
    assert len(p.alternatives) == 18


# --- adaptation and the stored composite -------------------------------------------------------


def _tray_scene(skill, cube_in_tray: Pose, tray: Pose) -> GoalScene:
    return GoalScene(
        (SceneObject("tray", tray), SceneObject("cube", tray.compose(cube_in_tray))), "tray scene"
    )


def test_an_adapted_action_keeps_the_hand_where_it_was_relative_to_the_placed_target(
    synthetic_skill,
):
    skill = synthetic_skill
    tray = Pose.of([0.5, -0.1, 0.01], quat_from_yaw(0.4))
    cube_in_tray = Pose.of([0.05, -0.03, 0.02], quat_from_yaw(-0.2))
    offset, actions = comp.adapt(skill, "tray", _tray_scene(skill, cube_in_tray, tray))
    assert np.allclose(offset.position, cube_in_tray.position, atol=1e-9)
    assert [a.index for a in actions] == [
        a.index for a in skill.actions if a.primitive.relative_object == "tray"
    ]
    old = skill.grounder.goal_offset
    for adapted in actions:
        before = skill.actions[adapted.index - 1].primitive.goal_offset
        # The hand relative to where the cube ends: the same before and after adaptation.
        hand_in_cube_old = old.inverse().compose(before)
        hand_in_cube_new = offset.inverse().compose(adapted.goal_offset)
        assert np.allclose(hand_in_cube_new.as_array(), hand_in_cube_old.as_array(), atol=1e-9)
    moved = comp.adapted_skill(skill, "tray", offset, actions)
    assert moved.goal == "tray" and moved.grounder.goal_offset == offset
    assert [a.eff for a in moved.actions] == [a.eff for a in skill.actions]


@pytest.fixture
def kb_with_skill(tmp_path, synthetic_skill):
    kb = KnowledgeBase(tmp_path / "kb")
    kb.save(dataclasses.replace(synthetic_skill, name="cube_to_tray"))
    return kb


def _scene_file(tmp_path, doc, name="scene.json"):
    path = tmp_path / name
    path.write_text(json.dumps(doc))
    return path


def test_compose_stores_a_composite_that_show_explain_and_load_read_back(
    kb_with_skill, tmp_path, capsys
):
    path = _scene_file(tmp_path, _doc())
    assert main(["compose", str(path), "--name", "tidy", "--kb", str(kb_with_skill.root)]) == 0
    out = capsys.readouterr().out
    assert "composed 'tidy'" in out and "cube_to_tray" in out and "memorised goal" in out
    assert kb_with_skill.has_composite("tidy")
    loaded = comp.load_composite(kb_with_skill, "tidy")
    assert [k.step.skill for k in loaded.components] == ["cube_to_tray"]
    assert np.allclose(loaded.skills[0].grounder.goal_offset.position, [0.0, 0.1, 0.02], atol=1e-6)
    assert main(["show", "tidy", "--kb", str(kb_with_skill.root)]) == 0
    assert "1. cube_to_tray: cube -> tray" in capsys.readouterr().out
    assert main(["explain", "tidy", "--kb", str(kb_with_skill.root)]) == 0
    text = capsys.readouterr().out
    assert "tray is the memorised goal object of cube_to_tray" in text
    assert "runs first" in text and "reference(cube_to_tray,tray,memorised_goal)." in text


@pytest.mark.parametrize(
    ("doc", "words"),
    [
        (
            {"format": "cobt-scene", "version": 1, "objects": {"cube": {"position": [0, 0, 0]}}},
            '"quaternion" is missing',
        ),
        (
            _doc(
                banana={"position": [0.3, 0.3, 0.0], "quaternion": [1, 0, 0, 0]},
                **_doc()["objects"],
            ),
            "unknown_object",
        ),
        (_doc(tray=_doc()["objects"]["tray"]), "nothing_placed"),
    ],
)
def test_a_bad_goal_scene_is_a_specific_error_and_nothing_is_stored(
    kb_with_skill, tmp_path, capsys, doc, words
):
    path = _scene_file(tmp_path, doc)
    assert main(["compose", str(path), "--name", "tidy", "--kb", str(kb_with_skill.root)]) == 2
    err = capsys.readouterr().err
    assert words in err
    assert kb_with_skill.composite_names() == []
    assert not (kb_with_skill.root / "composites").exists() or not any(
        (kb_with_skill.root / "composites").iterdir()
    )


def test_compose_refuses_a_name_of_a_skill_and_an_empty_knowledge_base(kb_with_skill, tmp_path):
    scene = scene_from_dict(_doc())
    with pytest.raises(Exception, match="'cube_to_tray' is a skill"):
        comp.compose_from_kb(scene, "cube_to_tray", kb_with_skill)
    with pytest.raises(CompositionError, match="has no skills"):
        comp.compose_from_kb(scene, "tidy", KnowledgeBase(tmp_path / "empty"))


def test_a_composite_whose_skill_was_relearned_must_be_composed_again(
    kb_with_skill, synthetic_skill
):
    composite = comp.compose_from_kb(scene_from_dict(_doc()), "tidy", kb_with_skill)
    comp.save_composite(kb_with_skill, composite)
    relearned = dataclasses.replace(synthetic_skill, name="cube_to_tray", source="another demo")
    kb_with_skill.save(relearned)
    with pytest.raises(Exception, match="compose again"):
        comp.load_composite(kb_with_skill, "tidy")


def test_the_composite_tree_runs_each_skill_once_guarded_by_its_task_goal(synthetic_skill):
    a = dataclasses.replace(synthetic_skill, name="first")
    b = dataclasses.replace(synthetic_skill, name="second")
    root = build_composite_tree("both", [a, b])
    assert [c.name for c in root.children] == ["1. first: cube -> tray", "2. second: cube -> tray"]
    guard, run = root.children[0].children
    assert [c.name for c in run.children][0] == "start first"
    assert [c.name for c in run.children][-1] == "first completed"
    assert a.task_goal == ("o", "on_goal")
    assert len(guard.children) == 2
