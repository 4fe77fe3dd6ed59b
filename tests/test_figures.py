"""Figures: what is drawn is what was learned — counted in the SVG, not only a file that appeared."""

import dataclasses
import html
import json
import re
from collections import Counter

import py_trees
import pytest
from synthetic import NEAR_GOAL_LABELS, pick_place

from cobt import figures, pipeline, segmentation
from cobt.cli import main
from cobt.composition import renamed
from cobt.errors import CobtError, FigureError
from cobt.knowledge_base import KnowledgeBase
from cobt.tree import build_composite_tree, build_tree


@pytest.fixture(scope="module")
def five(synthetic_skill):
    """The five-action pick-and-place (conftest's skill) and its demonstration."""
    return pick_place(seed=0), synthetic_skill


@pytest.fixture(scope="module")
def six():
    """A six-action skill: a pause above the tray adds the o=near boundary of design §4 (the
    insert/erasing/pouring table), learned from a synthetic demonstration."""
    demo = pick_place(seed=0, extra_pause_in_transport=True)
    return demo, pipeline.learn(demo, "cube_over_tray")


@pytest.fixture(scope="module")
def kit(synthetic_skill):
    """A composite of three renamed copies of the pick-and-place skill."""
    skills = [
        renamed(synthetic_skill, f"piece{i}_to_tray", {"cube": f"piece{i}"}) for i in (1, 2, 3)
    ]
    return build_composite_tree("kit", skills)


def _ids(svg: str, pattern: str) -> list[str]:
    return re.findall(rf'id="({pattern})"', svg)


def _texts(svg: str) -> str:
    """The strings of the text drawn (matplotlib writes each one as a comment beside its glyphs)."""
    return "\n".join(html.unescape(t) for t in re.findall(r"<!-- (.*?) -->", svg))


def _drawn_kinds(svg: str) -> Counter:
    """Node kinds as drawn: the kind in each node's gid ``node-<kind>-<n>``."""
    return Counter(re.findall(r'id="node-([a-z]+)-\d+"', svg))


def _expected_kinds(root) -> Counter:
    """Node kinds from the tree itself: composites by type, leaves asking a question are checks."""
    kinds = Counter()
    for node in root.iterate():
        if isinstance(node, py_trees.composites.Selector):
            kinds["selector"] += 1
        elif isinstance(node, py_trees.composites.Parallel):
            kinds["parallel"] += 1
        elif isinstance(node, py_trees.composites.Sequence):
            kinds["sequence"] += 1
        elif node.name.endswith("?"):
            kinds["condition"] += 1
        else:
            kinds["action"] += 1
    return kinds


# --- the segmented demonstration ----------------------------------------------------------------


@pytest.mark.parametrize("case", ["five", "six"])
def test_segmentation_svg_has_a_line_per_change_point_and_boundary_and_a_label_per_action(
    case, request, tmp_path
):
    demo, skill = request.getfixturevalue(case)
    drawn = figures.segmentation_figure(demo, skill, tmp_path / "seg.svg")
    svg = drawn.path.read_text()
    # The detector's change points, found as the pipeline finds them.
    found = segmentation.segment(demo).change_points_
    assert len(found) > len(skill.boundaries)  # the detector proposes more than are kept
    assert len(_ids(svg, r"change-point-\d+")) == drawn.change_points == len(found)
    assert len(_ids(svg, r"boundary-\d+")) == drawn.boundaries == len(skill.boundaries)
    assert len(_ids(svg, r"action-\d+")) == drawn.actions == len(skill.actions)
    labels = [f"{a.index} {a.label}" for a in skill.actions]
    assert list(drawn.labels) == labels
    # Each action is named under the table; over the speed, by name where it fits, else number.
    names = re.findall(r'id="action-name-\d+">.*?<!-- (.*?) -->', svg, flags=re.S)
    assert names == labels
    over = re.findall(r'id="action-label-\d+">.*?<!-- (.*?) -->', svg, flags=re.S)
    assert [o in (label, label.split()[0]) for o, label in zip(over, labels, strict=True)] == [
        True
    ] * len(labels)
    assert over[0] == labels[0]  # a reach is long enough for its name
    assert len(_ids(svg, "gripper")) == 1 and drawn.gripper_events == 2


def test_the_six_action_figure_names_the_place_action_and_its_o_near_boundary(six, tmp_path):
    demo, skill = six
    assert [a.label for a in skill.actions] == NEAR_GOAL_LABELS
    svg = figures.segmentation_figure(demo, skill, tmp_path / "seg.svg").path.read_text()
    assert re.search(r'id="state-3-o">\s*<!-- near -->', svg)
    assert re.search(r'id="state-4-o">\s*<!-- on_goal -->', svg)


def test_state_table_shows_every_grounded_value_and_unknown_as_underscore(five, tmp_path):
    demo, skill = five
    svg = figures.segmentation_figure(demo, skill, tmp_path / "seg.svg").path.read_text()
    cells = dict(re.findall(r'id="state-(\d+-[goe])">\s*<!-- (.*?) -->', svg))
    assert len(cells) == 3 * len(skill.states)
    for k, state in enumerate(skill.states):
        for v in "goe":
            value = state.value(v)
            assert cells[f"{k}-{v}"] == (value if value is not None else "_")
    assert cells["0-g"] == "_" and cells["0-e"] == "not_near"


def test_segmentation_png_is_written_and_another_suffix_is_refused(five, tmp_path):
    demo, skill = five
    drawn = figures.segmentation_figure(demo, skill, tmp_path / "seg.png")
    assert drawn.path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    with pytest.raises(FigureError, match=r"\.pdf.*use \.png or \.svg"):
        figures.segmentation_figure(demo, skill, tmp_path / "seg.pdf")
    assert not (tmp_path / "seg.pdf").exists()
    assert issubclass(FigureError, CobtError)


# --- the behaviour tree -------------------------------------------------------------------------


@pytest.mark.parametrize("case", ["five", "six", "kit"])
def test_tree_svg_draws_every_node_once_with_its_kind_and_name(case, request, tmp_path):
    value = request.getfixturevalue(case)
    root = value if case == "kit" else build_tree(value[1])
    drawn = figures.tree_figure(root, tmp_path / "tree.svg")
    svg = drawn.path.read_text()
    expected = _expected_kinds(root)
    assert _drawn_kinds(svg) == expected
    assert {k: drawn.count(k) for k in expected} == dict(expected)
    assert drawn.nodes == sum(1 for _ in root.iterate())
    text = _texts(svg)
    assert all(node.name in text for node in root.iterate())
    for kind, glyph in (("sequence", "→"), ("selector", "?"), ("parallel", "⇉")):
        assert text.count(glyph + " ") >= expected[kind]


def test_tree_shapes_follow_the_py_trees_and_groot_conventions(five, tmp_path):
    svg = figures.tree_figure(build_tree(five[1]), tmp_path / "tree.svg").path.read_text()
    # Ellipses are drawn as Bézier curves (C), boxes and rectangles as straight lines only.
    for kind, curved in (("condition", True), ("action", False)):
        for body in re.findall(rf'<g id="node-{kind}-\d+">\s*<path d="([^"]*)"', svg):
            assert (" C " in body.replace("\n", " ")) == curved
    fills = re.findall(
        r'<g id="node-action-\d+">\s*<path [^>]*?style="fill: (#[0-9a-f]+)', svg, flags=re.S
    )
    assert fills and set(fills) == {"#3d85c6"}


@pytest.mark.parametrize("case", ["six", "kit"])
def test_layout_keeps_children_in_order_under_their_parent_and_never_overlaps_a_layer(
    case, request
):
    value = request.getfixturevalue(case)
    root = value if case == "kit" else build_tree(value[1])
    g = figures.tree_graph(root)
    pos = figures.tidy_layout(g)
    layers: dict[int, list[int]] = {}
    for n in sorted(g):  # pre-order: left to right within a layer
        layers.setdefault(g.nodes[n]["depth"], []).append(n)
    for nodes in layers.values():
        for a, b in zip(nodes[:-1], nodes[1:], strict=True):
            gap = (pos[b][0] - g.nodes[b]["width"] / 2) - (pos[a][0] + g.nodes[a]["width"] / 2)
            assert gap >= figures.GAP_IN - 1e-9
    for n in g:
        children = list(g.successors(n))
        if children:
            assert pos[n][0] == pytest.approx((pos[children[0]][0] + pos[children[-1]][0]) / 2)
            assert all(pos[c][1] < pos[n][1] for c in children)


def test_a_composite_figure_is_sized_to_its_layout_at_a_readable_text_size(five, kit, tmp_path):
    single = figures.tree_figure(build_tree(five[1]), tmp_path / "one.svg")
    composite = figures.tree_figure(kit, tmp_path / "kit.svg")
    assert composite.width_in > 2.5 * single.width_in
    assert composite.depth == single.depth + 3  # sequence, selector and run-sequence above it
    # Text is set at FONT_PT in a figure measured in inches: the layout, not the page, decides.
    assert single.height_in == pytest.approx(
        single.depth * figures.LAYER_IN + figures.NODE_H_IN + 2 * figures.MARGIN_IN
    )


def test_a_tree_png_has_the_size_of_its_layout_and_another_suffix_is_refused(five, tmp_path):
    drawn = figures.tree_figure(build_tree(five[1]), tmp_path / "tree.png")
    data = drawn.path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    width_px, height_px = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert width_px == pytest.approx(drawn.width_in * figures.PNG_DPI, abs=2)
    assert height_px == pytest.approx(drawn.height_in * figures.PNG_DPI, abs=2)
    with pytest.raises(FigureError, match=r"tree\.dot.*\.png or \.svg"):
        figures.tree_figure(build_tree(five[1]), tmp_path / "tree.dot")


def test_a_composite_without_a_drawing_convention_is_refused_by_name():
    class RoundRobin(py_trees.composites.Composite):
        def tick(self):
            yield self

    with pytest.raises(FigureError, match=r"'turns'.*RoundRobin.*Sequence, Selector, Parallel"):
        figures.tree_graph(RoundRobin(name="turns"))


# --- the command line ---------------------------------------------------------------------------


@pytest.fixture(scope="module")
def learned(tmp_path_factory):
    """A demonstration CSV learned by ``cobt learn --plot``, and its knowledge base."""
    d = tmp_path_factory.mktemp("cli")
    csv = d / "demo.csv"
    pick_place(seed=0).write_csv(csv)
    kb = d / "kb"
    return (
        csv,
        kb,
        main(["learn", str(csv), "--name", "p", "--kb", str(kb), "--plot", str(d / "learned.png")]),
        d,
    )


def test_learn_plot_draws_the_demonstration_it_learned(learned):
    csv, kb, rc, d = learned
    assert rc == 0
    assert (d / "learned.png").read_bytes()[:4] == b"\x89PNG"


def test_show_tree_and_plot_draw_the_stored_skill(learned, tmp_path, capsys):
    csv, kb, _, _ = learned
    assert (
        main(
            [
                "show",
                "p",
                "--kb",
                str(kb),
                "--tree",
                str(tmp_path / "t.svg"),
                "--plot",
                str(tmp_path / "s.svg"),
            ]
        )
        == 0
    )
    out = capsys.readouterr().out
    assert f"tree -> {tmp_path / 't.svg'}" in out and f"segmentation -> {tmp_path / 's.svg'}" in out
    skill = KnowledgeBase(kb).load("p")
    assert len(_ids((tmp_path / "s.svg").read_text(), r"boundary-\d+")) == len(skill.boundaries)
    assert _drawn_kinds((tmp_path / "t.svg").read_text()) == _expected_kinds(build_tree(skill))


@pytest.mark.parametrize("pause_above_tray", [False, True], ids=["five", "six"])
def test_show_plot_draws_the_stored_trace_when_the_demonstration_is_gone(
    pause_above_tray, tmp_path, capsys
):
    demo = pick_place(seed=0, extra_pause_in_transport=pause_above_tray)
    csv = tmp_path / "demo.csv"
    demo.write_csv(csv)
    kb = tmp_path / "kb"
    assert main(["learn", str(csv), "--name", "p", "--kb", str(kb)]) == 0
    csv.unlink()  # another machine's file, or one moved since
    assert main(["show", "p", "--kb", str(kb), "--plot", str(tmp_path / "s.svg")]) == 0
    assert f"segmentation -> {tmp_path / 's.svg'}" in capsys.readouterr().out
    skill = KnowledgeBase(kb).load("p")
    svg = (tmp_path / "s.svg").read_text()
    assert len(_ids(svg, r"boundary-\d+")) == len(skill.boundaries) == 6 + pause_above_tray
    assert len(_ids(svg, r"action-\d+")) == len(skill.actions)
    # the detector's change points as learning found them in the file that is gone
    found = segmentation.segment(demo).change_points_
    assert len(_ids(svg, r"change-point-\d+")) == len(found)
    cells = dict(re.findall(r'id="state-(\d+-[goe])">\s*<!-- (.*?) -->', svg))
    assert cells == {
        f"{k}-{v}": state.value(v) or "_" for k, state in enumerate(skill.states) for v in "goe"
    }


def test_a_trace_is_what_the_demonstration_draws(five, tmp_path):
    demo, skill = five
    assert skill.trace is not None  # learning keeps it
    stored = segmentation.SegmentationTrace.from_dict(skill.trace.as_dict(), "trace.json")
    from_demo = figures.segmentation_figure(demo, skill, tmp_path / "demo.svg")
    from_trace = figures.trace_figure(stored, skill, tmp_path / "trace.svg")
    assert dataclasses.replace(from_trace, path=from_demo.path) == from_demo
    assert len(stored.t) == len(stored.speed) == len(stored.gripper) < demo.n_samples / 5


def _old_skill(tmp_path):
    """A skill stored before traces were kept: its version folder has no trace.json."""
    csv = tmp_path / "demo.csv"
    pick_place(seed=0).write_csv(csv)
    kb = KnowledgeBase(tmp_path / "kb")
    assert main(["learn", str(csv), "--name", "p", "--kb", str(kb.root)]) == 0
    (kb.path("p") / "trace.json").unlink()
    return csv, kb


def test_show_plot_of_an_old_skill_names_the_demonstration_when_it_changed_or_is_gone(
    tmp_path, capsys
):
    csv, kb = _old_skill(tmp_path)
    assert kb.trace("p") is None
    assert main(["show", "p", "--kb", str(kb.root), "--plot", str(tmp_path / "s.svg")]) == 0
    capsys.readouterr()
    csv.write_text(csv.read_text() + "\n")
    assert main(["show", "p", "--kb", str(kb.root), "--plot", str(tmp_path / "s.png")]) == 2
    err = capsys.readouterr().err
    assert str(csv) in err and "has changed" in err and "re-learn" in err
    csv.unlink()
    assert main(["show", "p", "--kb", str(kb.root), "--plot", str(tmp_path / "s.png")]) == 2
    err = capsys.readouterr().err
    assert str(csv) in err and "does not exist" in err
    assert not (tmp_path / "s.png").exists()


@pytest.mark.parametrize(
    "damage, says",
    [
        (lambda t: "{not json", "is corrupt"),
        (lambda t: t.replace('"t_s": [', '"t_s": [1e9, '), "not in time order"),
        (lambda t: t.replace('"speed_m_s": [', '"speed_m_s": [NaN, '), "not finite"),
        (lambda t: t.replace('"gripper": [', '"gripper": [0.5, '), "one each per grid time"),
        (lambda t: t.replace('"format": "cobt-segmentation-trace"', '"format": "x"'), "format"),
        (lambda t: t.replace('"n_samples": ', '"n_samples": -'), "n_samples"),
        (lambda t: t.replace('"boundaries_s": [', '"boundaries_s": [0.0, '), "7 boundaries"),
        (lambda t: '["a list"]', "not a JSON object"),
    ],
    ids=["json", "order", "nan", "lengths", "format", "count", "boundaries", "type"],
)
def test_a_corrupt_trace_is_a_clear_error_and_the_skill_still_loads(damage, says, tmp_path, capsys):
    csv = tmp_path / "demo.csv"
    pick_place(seed=0).write_csv(csv)
    kb = KnowledgeBase(tmp_path / "kb")
    assert main(["learn", str(csv), "--name", "p", "--kb", str(kb.root)]) == 0
    trace = kb.path("p") / "trace.json"
    trace.write_text(damage(trace.read_text()))
    capsys.readouterr()
    assert main(["show", "p", "--kb", str(kb.root), "--plot", str(tmp_path / "s.svg")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("cobt: error:") and says in err and "Traceback" not in err
    assert not (tmp_path / "s.svg").exists()
    assert main(["show", "p", "--kb", str(kb.root)]) == 0  # running it needs no figure


def test_learn_plot_with_a_wrong_suffix_stores_nothing(tmp_path, capsys):
    csv = tmp_path / "demo.csv"
    pick_place(seed=0).write_csv(csv)
    assert (
        main(
            [
                "learn",
                str(csv),
                "--name",
                "p",
                "--kb",
                str(tmp_path / "kb"),
                "--plot",
                str(tmp_path / "s.jpg"),
            ]
        )
        == 2
    )
    assert ".jpg" in capsys.readouterr().err
    assert not (tmp_path / "kb" / "p").exists()


def test_show_tree_draws_a_composite_and_refuses_to_plot_it(synthetic_skill, tmp_path, capsys):
    kb = KnowledgeBase(tmp_path / "kb")
    kb.save(dataclasses.replace(synthetic_skill, name="cube_to_tray"))
    scene = tmp_path / "scene.json"
    scene.write_text(
        json.dumps(
            {
                "format": "cobt-scene",
                "version": 1,
                "objects": {
                    "cube": {"position": [0.4, 0.1, 0.03], "quaternion": [1, 0, 0, 0]},
                    "tray": {"position": [0.4, 0.0, 0.01], "quaternion": [1, 0, 0, 0]},
                },
            }
        )
    )
    assert main(["compose", str(scene), "--name", "tidy", "--kb", str(kb.root)]) == 0
    capsys.readouterr()
    assert main(["show", "tidy", "--kb", str(kb.root), "--tree", str(tmp_path / "c.svg")]) == 0
    assert "tree ->" in capsys.readouterr().out
    svg = (tmp_path / "c.svg").read_text()
    from cobt.composition import load_composite

    assert _drawn_kinds(svg) == _expected_kinds(load_composite(kb, "tidy").tree())
    assert "composite tidy" in _texts(svg)
    assert main(["show", "tidy", "--kb", str(kb.root), "--plot", str(tmp_path / "c.png")]) == 2
    assert "cube_to_tray" in capsys.readouterr().err
