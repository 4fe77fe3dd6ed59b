"""BehaviorTree.CPP v4: the exported XML loads and runs in the real engine (behaviortreepy), and an
edited tree is imported, checked and run, or refused with its line."""

import xml.etree.ElementTree as ET

import pytest

from cobt import pipeline
from cobt.btcpp import import_tree, imported_skill, load, to_xml
from cobt.cli import main
from cobt.errors import BtcppError, TreeImportError
from cobt.knowledge_base import KnowledgeBase
from cobt.sim.recorder import record, write_csv
from cobt.sim.trial import run_trial
from cobt.tree import build_tree, render_text

try:
    import behaviortreepy  # noqa: F401

    NO_BTCPP = ""
except ImportError as exc:  # reported as the skip reason of every test that needs the engine
    NO_BTCPP = f"behaviortreepy (BehaviorTree.CPP v4) does not import: {exc}"
needs_btcpp = pytest.mark.skipif(bool(NO_BTCPP), reason=NO_BTCPP or "available")


def _learn(tmp_path_factory, task: str, name: str):
    d = tmp_path_factory.mktemp(task)
    write_csv(record(task, seed=0), d / "demo.csv")
    kb = KnowledgeBase(d / "kb")
    return pipeline.learn_file(d / "demo.csv", name, kb), kb


@pytest.fixture(scope="module")
def recorded(tmp_path_factory):
    """A pick-and-place skill learned from a recorded demonstration, and its knowledge base."""
    return _learn(tmp_path_factory, "pick_place", "cube_to_tray")


@pytest.fixture(scope="module")
def skill(recorded):
    return recorded[0]


@pytest.fixture(scope="module")
def xml(skill):
    return to_xml(build_tree(skill), skill.name)


# -- export ----------------------------------------------------------------------------------------


def test_export_declares_its_custom_node_types_and_ports_in_a_tree_nodes_model(xml):
    model = ET.fromstring(xml).find("TreeNodesModel")
    assert model is not None
    run = model.find("SubTree[@ID='RunPrimitive']")
    assert [p.get("name") for p in run.findall("input_port")] == [
        "skill",
        "action",
        "relative_object",
    ]
    assert model.find("Action[@ID='PrimitiveStep']") is not None
    # Every attribute on a RunPrimitive in the tree is a declared port.
    ports = {p.get("name") for p in run.findall("input_port")} | {"ID", "name"}
    for node in ET.fromstring(xml).iter("SubTree"):
        assert set(node.attrib) <= ports


def test_conditions_are_scripts_over_the_grounded_state(xml):
    codes = [n.get("code") for n in ET.fromstring(xml).iter("ScriptCondition")]
    assert "g == 'close'" in codes and "e == 'not_near'" in codes and "done_5" in codes


@needs_btcpp
def test_the_exported_pick_and_place_tree_loads_in_btcpp(skill, xml):
    tree = load(xml)
    assert tree.root_node().name() == f"{skill.actions[-1].index} {skill.actions[-1].label}"


@needs_btcpp
def test_the_exported_tree_of_a_six_action_skill_loads_in_btcpp(tmp_path_factory):
    six, _ = _learn(tmp_path_factory, "insert", "peg_into_slot")
    assert len(six.actions) == 6
    xml = to_xml(build_tree(six), six.name)
    # The approach's o=near effect is met by o=on_goal too (cobt.tree.satisfies).
    assert "o == 'near' || o == 'on_goal'" in xml
    load(xml)


@needs_btcpp
def test_btcpp_refuses_the_export_it_was_given_before_ports_were_declared():
    old = (
        '<root BTCPP_format="4"><BehaviorTree ID="T"><Condition ID="StateIs" variable="g" '
        'value="close"/></BehaviorTree></root>'
    )
    with pytest.raises(BtcppError, match="refused"):
        load(old)


@needs_btcpp
def test_a_composite_tree_loads_in_btcpp_with_each_skills_entries_apart(synthetic_skill):
    from dataclasses import replace

    from cobt.tree import build_composite_tree

    other = replace(synthetic_skill, name="cube-two")
    xml = to_xml(build_composite_tree("kit", [synthetic_skill, other]), "kit")
    assert "cube_to_tray_g == 'close'" in xml and "cube_two_g == 'close'" in xml
    assert 'code="cube_two_finished := true"' in xml
    load(xml)


def test_cli_show_writes_the_btcpp_xml(recorded, tmp_path, capsys):
    skill, kb = recorded
    out = tmp_path / "tree.xml"
    assert main(["show", skill.name, "--kb", str(kb.root), "--xml", str(out)]) == 0
    assert out.read_text() == to_xml(build_tree(skill), skill.name)


# -- running in BT.CPP -----------------------------------------------------------------------------


@needs_btcpp
@pytest.mark.parametrize("seed,reverse", [(100, False), (101, True)])
def test_btcpp_runs_a_trial_tick_for_tick_as_py_trees_does(skill, seed, reverse):
    ref = run_trial(skill, "pick_place", seed, reverse=reverse)
    got = run_trial(skill, "pick_place", seed, reverse=reverse, engine="btcpp")
    assert ref.success and got.success, (ref.reason, got.reason)
    assert (got.ticks, got.sim_time_s, got.reason) == (ref.ticks, ref.sim_time_s, ref.reason)


@needs_btcpp
def test_btcpp_reachieves_what_moving_the_objects_undid(skill):
    from cobt.sim.reactive import ReactiveHarness

    harness = ReactiveHarness(skill, "pick_place", seed=3)
    r = run_trial(skill, "pick_place", 3, perturb=harness, engine="btcpp")
    assert len(harness.log) == 3 and all("moved" in m for m in harness.log), harness.log
    assert r.success, r.reason


# -- import ----------------------------------------------------------------------------------------


def _edit(xml: str, change) -> str:
    """The XML after ``change(main tree root element)``, rewritten as an editor would."""
    doc = ET.fromstring(xml)
    change(doc.find("BehaviorTree").find("*"))
    return ET.tostring(doc, encoding="unicode")


def _find(root, name):
    return next(e for e in root.iter() if e.get("name") == name)


def _parent(root, child):
    return next(e for e in root.iter() if child in list(e))


def remove_a_condition(root):
    effects = _find(root, "effects of 3 hold")
    effects.remove(next(c for c in effects if c.get("code") == "e == 'near'"))


def _swap(fallback):
    check, run = list(fallback)
    fallback.remove(check)
    fallback.append(check)


def reorder_a_fallback(root):
    # The root tries the chain before checking that the retreat's effects already hold.
    _swap(root)


def drop_an_action(root):
    # The grasp runs without a reach before it: its DMP starts wherever the hand is.
    seq = _find(root, "achieve 2")
    seq.remove(_find(seq, "1 reach"))


@pytest.mark.parametrize(
    "change,check",
    [
        (remove_a_condition, lambda t, t0: t.count("e=near?") == t0.count("e=near?") - 1),
        (reorder_a_fallback, lambda t, t0: t.index("achieve 5") < t.index("effects of 5 hold")),
        (drop_an_action, lambda t, t0: "Action 1 reach" in t0 and "Action 1 reach" not in t),
    ],
)
def test_an_edited_tree_is_imported_stored_and_runs(recorded, tmp_path, change, check):
    skill, kb = recorded
    path = tmp_path / "edited.xml"
    path.write_text(_edit(to_xml(build_tree(skill), skill.name), change))
    assert (
        main(["tree", "import", skill.name, str(path), "--name", "edited", "--kb", str(kb.root)])
        == 0
    )
    new = kb.load("edited")
    assert new.tree is not None
    # the original's segmentation trace comes along: its figure needs no demonstration file
    assert len(kb.trace("edited").boundaries) == len(new.boundaries) == len(skill.boundaries)
    assert check(render_text(build_tree(new)), render_text(build_tree(skill)))
    # The stored tree is what is exported again, and what runs.
    assert import_tree(new, to_xml(build_tree(new), "edited")) == new.tree
    # One edit runs in both engines, tick for tick; the others in py_trees (each trial ~10 s).
    both = change is reorder_a_fallback and not NO_BTCPP
    engines = ("py_trees", "btcpp") if both else ("py_trees",)
    results = [run_trial(new, "pick_place", 100, engine=e) for e in engines]
    assert all(r.success for r in results), [r.reason for r in results]
    assert len({r.ticks for r in results}) == 1


@pytest.mark.parametrize("engine", ["py_trees", pytest.param("btcpp", marks=needs_btcpp)])
def test_a_reach_tried_before_its_check_restarts_forever(skill, engine):
    # The reach's fallback runs the reach first: each tick after it completes, it starts again,
    # so the grasp never runs. Both engines run the imported structure, so both loop.
    import numpy as np

    from cobt.executor import execute
    from cobt.sim.robot import SimRobot
    from cobt.sim.tasks import sample_placements

    edited = _edit(
        to_xml(build_tree(skill), skill.name), lambda root: _swap(_find(root, "1 reach"))
    )
    looping = imported_skill(skill, import_tree(skill, edited), "looping", "edited.xml")
    robot = SimRobot(
        task="pick_place",
        placements=sample_placements("pick_place", np.random.default_rng(100)),
        seed=100,
    )
    status, ticks, tip = execute(robot, [looping], max_time_s=6.0, engine=engine)
    assert (str(status), tip) == ("Status.RUNNING", "Action 1 reach")
    assert robot.gripper() < 0.1  # never grasped


def _line_of(text: str, needle: str) -> int:
    return next(i for i, line in enumerate(text.splitlines(), 1) if needle in line)


@pytest.mark.parametrize(
    "old,new,reason",
    [
        (
            "code=\"g == 'close'\"",
            "code=\"g == 'closed'\"",
            "g=closed is not a condition of the domain",
        ),
        ("code=\"o == 'on_goal'\"", "code=\"o == 'near'\"", "o=on_goal entails o=near"),
        ('action="2"', 'action="9"', "action='9' is not an action of 'cube_to_tray'"),
        ('<ScriptCondition name="g=close?"', '<StateIs name="g=close?"', "node type 'StateIs'"),
        ('success_count="-1"', 'success_count="1"', "only success on all children"),
        ('action="3" relative_object="tray"', 'action="3" relative_object="cube"', "must stay"),
    ],
)
def test_a_broken_tree_is_refused_naming_its_line_and_the_reason(skill, xml, old, new, reason):
    broken = xml.replace(old, new, 1)
    assert broken != xml
    line = _line_of(broken, new)
    with pytest.raises(TreeImportError) as err:
        import_tree(skill, broken, "edited.xml")
    assert f"edited.xml:{line}:" in str(err.value) and reason in str(err.value)


def test_malformed_xml_is_refused_with_the_parsers_line(skill, xml):
    lines = xml.splitlines()
    k = _line_of(xml, "Action 3 transport")
    lines[k - 1] = lines[k - 1].replace("/>", ">")
    with pytest.raises(TreeImportError, match=r"edited.xml:\d+: not well-formed"):
        import_tree(skill, "\n".join(lines), "edited.xml")


def test_cli_refuses_a_broken_tree_and_stores_nothing(recorded, tmp_path, capsys):
    skill, kb = recorded
    path = tmp_path / "broken.xml"
    text = to_xml(build_tree(skill), skill.name).replace('action="4"', 'action="0"')
    path.write_text(text)
    rc = main(["tree", "import", skill.name, str(path), "--name", "broken", "--kb", str(kb.root)])
    assert rc == 2 and "broken" not in kb
    line = _line_of(text, 'action="0"')
    assert f"{path}:{line}:" in capsys.readouterr().err


def test_a_tree_without_actions_is_refused(skill, xml):
    no_action = _edit(xml, lambda root: root.remove(_find(root, "achieve 5")))
    with pytest.raises(TreeImportError, match="runs no action"):
        imported_skill(skill, import_tree(skill, no_action, "x.xml"), "none", "x.xml")


def test_an_unedited_export_imports_to_the_same_tree(skill, xml):
    from dataclasses import replace

    same = replace(skill, tree=import_tree(skill, xml, "tree.xml"))
    assert to_xml(build_tree(same), skill.name) == xml
