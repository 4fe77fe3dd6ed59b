"""Figures: a segmented demonstration and a behaviour tree, drawn as PNG or SVG files.

:func:`segmentation_figure` draws a demonstration the way the paper does: the end-effector speed
over time with the change points the detector found, the boundaries kept and the actions between
them, the gripper signal, and the grounded state (g, o, e) at every boundary.

:func:`tree_figure` draws a py_trees tree (the one :func:`cobt.tree.build_tree` or
:func:`cobt.tree.build_composite_tree` returns — the tree that runs) with the conventions of
py_trees and Groot: Sequence ``→`` box, Selector (Fallback) ``?`` box, Parallel ``⇉`` box,
condition leaves as ellipses, action leaves as filled rectangles, each labelled with its node's name.

Every drawn element carries a gid (``boundary-3``, ``change-point-0``, ``node-condition-12``…), which
the SVG back end writes as the ``id`` of the element's group: a reader (or a test) can find and
count what was drawn. The functions return a small record of what they drew and print nothing.

The command line draws them: ``cobt learn DEMO.csv --name N --plot FILE``, ``cobt show N --plot FILE``
and ``cobt show N --tree FILE`` (skills and composites); ``make figures`` regenerates the README's
images ``docs/segmentation.png`` and ``docs/tree.png``.

Long because the two figures share their file handling, labels and the artists' ids that the
tests count; the tree layout is a small algorithm of its own.
"""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import networkx as nx  # noqa: E402
import numpy as np  # noqa: E402
import py_trees  # noqa: E402
from matplotlib.font_manager import FontProperties  # noqa: E402
from matplotlib.patches import Ellipse, FancyBboxPatch, Patch, Rectangle  # noqa: E402
from matplotlib.textpath import text_to_path  # noqa: E402

from . import segmentation, tree  # noqa: E402
from .demonstration import Demonstration, read_csv  # noqa: E402
from .errors import FigureError  # noqa: E402
from .skill import Skill  # noqa: E402

SUFFIXES = (".png", ".svg")
PNG_DPI = 150
MAX_PNG_PIXELS = 16000  # longest side of a PNG; bigger trees get a lower resolution (or use SVG)

# The leaves that check a condition (drawn as ellipses); every other leaf acts (a filled rectangle).
CONDITION_TYPES = (tree.Condition, tree.Completed, tree.SkillCompleted)
NODE_KINDS = ("sequence", "selector", "parallel", "decorator", "condition", "action")
GLYPHS = {"sequence": "→", "selector": "?", "parallel": "⇉", "decorator": "◇"}

_STATE_COLOURS = {
    "open": "#d9ead3",
    "close": "#f4cccc",
    "near": "#fff2cc",
    "on_goal": "#c9daf8",
    "not_near": "#eeeeee",
    None: "#ffffff",
}
_ACTION_COLOURS = ("#dbe8f6", "#f6eadb")
SEGMENTATION_SIZE_IN = (11.0, 7.0)
TIME_AXIS_IN = 9.9  # width of the time axes in that figure, inches (the rest is tick labels)
ACTION_PT = 9.5


@dataclass(frozen=True)
class SegmentationFigure:
    """What :func:`segmentation_figure` drew into ``path``: ``change_points`` the detector's raw
    change points, ``boundaries`` the boundaries kept (K+1), ``actions`` the actions between them
    (K) and their ``labels`` ("1 reach", …), ``gripper_events`` the gripper's open/close events."""

    path: Path
    change_points: int
    boundaries: int
    actions: int
    labels: tuple[str, ...]
    gripper_events: int


@dataclass(frozen=True)
class TreeFigure:
    """What :func:`tree_figure` drew into ``path``: the number of nodes of each kind, the tree's
    ``depth`` (layers below the root) and the figure's size, inches."""

    path: Path
    sequences: int
    selectors: int
    parallels: int
    decorators: int
    conditions: int
    actions: int
    depth: int
    width_in: float
    height_in: float

    @property
    def nodes(self) -> int:
        return (
            self.sequences
            + self.selectors
            + self.parallels
            + self.decorators
            + self.conditions
            + self.actions
        )

    @property
    def summary(self) -> str:
        """What was drawn, in words: nodes, layers and size."""
        return (
            f"{self.nodes} nodes in {self.depth + 1} layers, "
            f"{self.width_in:.1f} × {self.height_in:.1f} in"
        )

    def count(self, kind: str) -> int:
        """Nodes drawn of ``kind``, one of :data:`NODE_KINDS`."""
        if kind not in NODE_KINDS:
            raise FigureError(f"no node kind {kind!r}; the kinds are {', '.join(NODE_KINDS)}")
        return getattr(self, kind + "s")


def figure_path(path: str | Path) -> Path:
    """``path`` as a figure file; :class:`FigureError` unless it ends in .png or .svg."""
    p = Path(path)
    if p.suffix.lower() not in SUFFIXES:
        raise FigureError(
            f"{p}: cannot write a figure as {p.suffix or 'a file without suffix'!r}; "
            f"use {' or '.join(SUFFIXES)}"
        )
    return p


def _save(fig, path: Path, dpi: float = PNG_DPI) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    # No timestamps or random ids in the file: regenerating an unchanged figure changes no byte.
    if path.suffix.lower() == ".svg":
        with plt.rc_context({"svg.hashsalt": "cobt"}):
            fig.savefig(path, format="svg", metadata={"Date": None})
    else:
        fig.savefig(path, format="png", dpi=dpi, metadata={"Software": None})
    plt.close(fig)


def source_demonstration(skill: Skill) -> Demonstration:
    """The demonstration ``skill`` was learned from, re-read from its CSV file ``skill.source``.

    Raises :class:`FigureError` when the file is gone or is no longer the file learned from (its
    SHA-256 differs from ``skill.source_sha256``; skills stored without a digest are not checked).
    """
    path = Path(skill.source)
    if not path.is_file():
        raise FigureError(
            f"skill {skill.name!r} was learned from {path}, which does not exist "
            "(any more); restore the file or re-learn the skill from a demonstration"
        )
    if skill.source_sha256:
        digest = hashlib.sha256(path.read_bytes()).hexdigest()
        if digest != skill.source_sha256:
            raise FigureError(
                f"{path} has changed since skill {skill.name!r} was learned from it "
                f"(sha256 {digest[:12]}…, learned from {skill.source_sha256[:12]}…); "
                "restore the file or re-learn the skill"
            )
    return read_csv(path)


# --- the segmented demonstration ----------------------------------------------------------------


def segmentation_figure(demo: Demonstration, skill: Skill, path: str | Path) -> SegmentationFigure:
    """Draw ``demo`` segmented as ``skill`` was learned from it into ``path`` (.png or .svg): the
    demonstration is segmented again and drawn as :func:`trace_figure` draws a stored trace."""
    seg = segmentation.segment(demo, skill.grounder.gripper_threshold)
    return trace_figure(segmentation.segmentation_trace(demo, seg, skill.boundaries), skill, path)


def skill_figure(
    skill: Skill, path: str | Path, trace: segmentation.SegmentationTrace | None = None
) -> SegmentationFigure:
    """The segmentation figure of a stored skill: from its trace (``trace``, or the one it was
    learned with), else from its demonstration file re-read (:func:`source_demonstration`: skills
    stored before traces were kept)."""
    trace = trace if trace is not None else skill.trace
    if trace is None:
        return segmentation_figure(source_demonstration(skill), skill, path)
    return trace_figure(trace, skill, path)


def trace_figure(
    trace: segmentation.SegmentationTrace, skill: Skill, path: str | Path
) -> SegmentationFigure:
    """Draw the segmentation ``trace`` of ``skill``'s demonstration into ``path`` (.png or .svg).

    Three panels over time (seconds from the first sample): the end-effector speed (m/s) with the
    detector's change points (thin dashed, gid ``change-point-i``), the rest/motion threshold, the
    kept boundaries (solid, gid ``boundary-k``) and the actions between them (shaded, labelled
    "a label", gid ``action-a``); the gripper's closedness (0 open … 1 closed, gid ``gripper``); and
    a table of the grounded state g, o, e at each boundary (``_`` unknown, gid ``state-k-v``; values
    that changed since the previous boundary in bold), joined to its boundary by a thin line.
    """
    out = figure_path(path)
    if len(trace.boundaries) != len(skill.boundaries):
        raise FigureError(
            f"the segmentation trace of skill {skill.name!r} has {len(trace.boundaries)} "
            f"boundaries, the skill {len(skill.boundaries)}: it is not this skill's trace"
        )
    prof_t = trace.t
    t_end = max(float(trace.duration), float(prof_t[-1]), 1e-9)
    bounds = [float(b) for b in trace.boundaries]

    fig = plt.figure(figsize=SEGMENTATION_SIZE_IN, layout="constrained")
    grid = fig.add_gridspec(3, 1, height_ratios=(3.2, 1.0, 1.75))
    ax_v = fig.add_subplot(grid[0])
    ax_g = fig.add_subplot(grid[1], sharex=ax_v)
    ax_s = fig.add_subplot(grid[2])
    ax_v.set_xlim(0.0, t_end)

    top = max(float(trace.speed.max()), 1e-6) * 1.28
    ax_v.set_ylim(0.0, top)
    for a, action in enumerate(skill.actions):
        s, e = bounds[action.index - 1], bounds[action.index]
        for ax in (ax_v, ax_g):
            ax.axvspan(
                s,
                e,
                color=_ACTION_COLOURS[a % 2],
                lw=0,
                zorder=0,
                gid=f"action-{action.index}" if ax is ax_v else None,
            )
        # Alternate two heights so the labels of short actions (a grasp's pause) do not collide;
        # an action too short for its name shows its number (the table below names every action).
        y = top * (0.955 if a % 2 == 0 else 0.885)
        label = f"{action.index} {action.label}"
        if _text_width_in(label, ACTION_PT) > (e - s) / t_end * TIME_AXIS_IN:
            label = str(action.index)
        ax_v.text(
            (s + e) / 2,
            y,
            label,
            ha="center",
            va="top",
            fontsize=ACTION_PT,
            gid=f"action-label-{action.index}",
            zorder=4,
            bbox={"boxstyle": "round,pad=0.15", "fc": "white", "ec": "none", "alpha": 0.8},
        )
    ax_v.plot(prof_t, trace.speed, color="#1f4e79", lw=1.3, label="speed", gid="speed", zorder=3)
    ax_v.axhline(
        trace.threshold,
        color="#7f7f7f",
        lw=0.8,
        ls=":",
        zorder=2,
        label=f"rest/motion {trace.threshold:.3f} m/s",
        gid="threshold",
    )
    for i, cp in enumerate(trace.change_points):
        ax_v.axvline(
            float(cp),
            color="#b45f06",
            lw=0.8,
            ls=(0, (3, 2)),
            zorder=2,
            label="change point" if i == 0 else "_change point",
            gid=f"change-point-{i}",
        )
    for k, tb in enumerate(bounds):
        ax_v.axvline(
            tb,
            color="#990000",
            lw=1.8,
            zorder=3,
            label="boundary" if k == 0 else "_boundary",
            gid=f"boundary-{k}",
        )
        ax_g.axvline(tb, color="#990000", lw=1.2, zorder=3)
    ax_v.set_ylabel("end-effector speed (m/s)")
    ax_v.legend(
        loc="lower right",
        bbox_to_anchor=(1.0, 1.0),
        ncol=4,
        fontsize=8.5,
        frameon=False,
        borderaxespad=0.2,
        handlelength=1.8,
        columnspacing=1.2,
    )
    ax_v.set_title(
        f"{skill.name}: {skill.target} → {skill.goal}, {len(skill.actions)} actions, "
        f"{trace.n_samples} samples ({trace.duration:.1f} s)",
        fontsize=10.5,
        loc="left",
    )
    ax_v.tick_params(labelbottom=False)

    ax_g.plot(prof_t, trace.gripper, color="#38761d", lw=1.3, gid="gripper")
    ax_g.axhline(trace.gripper_threshold, color="#7f7f7f", lw=0.8, ls=":")
    lo, hi = float(np.min(trace.gripper)), float(np.max(trace.gripper))
    pad = max(0.08 * (hi - lo), 0.02)
    ax_g.set_ylim(lo - pad, hi + pad)
    ax_g.set_ylabel("gripper\n(closedness)")
    ax_g.set_xlabel("time (s)")

    _state_table(ax_s, skill, bounds, t_end)
    _save(fig, out)
    return SegmentationFigure(
        path=out,
        change_points=len(trace.change_points),
        boundaries=len(bounds),
        actions=len(skill.actions),
        labels=tuple(f"{a.index} {a.label}" for a in skill.actions),
        gripper_events=trace.gripper_events,
    )


def _state_table(ax, skill: Skill, bounds: Sequence[float], t_end: float) -> None:
    """The grounded states as a table, one column per boundary at even spacing, each column joined
    to its boundary's time on the axis above."""
    n = len(bounds)
    ax.set_xlim(0.0, 1.0)
    ax.set_ylim(-1.0, 4.6)
    ax.axis("off")
    cols = [(k + 0.5) / n for k in range(n)]
    width = min(0.9 / n, 0.14)
    rows = {"g": 2.5, "o": 1.5, "e": 0.5}
    for k, (state, x) in enumerate(zip(skill.states, cols, strict=True)):
        prev = skill.states[k - 1] if k else None
        # The table spans the time axes' width (one grid column): x = t / t_end is the boundary.
        xb = bounds[k] / t_end
        ax.plot([xb, xb, x], [4.6, 4.25, 3.75], color="#990000", lw=0.7, clip_on=False)
        ax.text(
            x,
            3.45,
            f"k={k}  {skill.times[k]:.1f} s",
            ha="center",
            va="center",
            fontsize=8.5,
            gid=f"state-{k}",
        )
        for v, y in rows.items():
            value = state.value(v)
            changed = prev is not None and prev.value(v) != value
            ax.add_patch(
                Rectangle(
                    (x - width / 2, y - 0.45),
                    width,
                    0.9,
                    fc=_STATE_COLOURS[value],
                    ec="#999999",
                    lw=0.6,
                )
            )
            ax.text(
                x,
                y,
                value if value is not None else "_",
                ha="center",
                va="center",
                fontsize=8.5,
                fontweight="bold" if changed else "normal",
                gid=f"state-{k}-{v}",
            )
    for v, y in rows.items():
        ax.text(
            cols[0] - width / 2 - 0.008,
            y,
            v,
            ha="right",
            va="center",
            fontsize=10,
            fontweight="bold",
        )
    # The actions between the boundaries: action a goes from state a−1 to state a.
    for action in skill.actions:
        left, right = cols[action.index - 1], cols[action.index]
        ax.annotate(
            "",
            xy=(right, -0.5),
            xytext=(left, -0.5),
            arrowprops={
                "arrowstyle": "-|>",
                "color": "#990000",
                "lw": 0.8,
                "shrinkA": 4,
                "shrinkB": 4,
            },
        )
        ax.text(
            (left + right) / 2,
            -0.5,
            f"{action.index} {action.label}",
            ha="center",
            va="center",
            fontsize=ACTION_PT,
            gid=f"action-name-{action.index}",
            bbox={"boxstyle": "round,pad=0.2", "fc": "white", "ec": "none"},
        )


# --- the behaviour tree -------------------------------------------------------------------------

FONT_PT = 8.0
LAYER_IN = 0.62  # vertical distance between layers, inches
GAP_IN = 0.14  # least horizontal gap between two nodes of one layer, inches
PAD_IN = 0.10  # text to box edge, inches
NODE_H_IN = 0.30
MARGIN_IN = 0.3


def node_kind(node: py_trees.behaviour.Behaviour) -> str:
    """The kind of a tree node as drawn: one of :data:`NODE_KINDS`."""
    if isinstance(node, py_trees.composites.Selector):
        return "selector"
    if isinstance(node, py_trees.composites.Parallel):
        return "parallel"
    if isinstance(node, py_trees.composites.Sequence):
        return "sequence"
    if isinstance(node, py_trees.decorators.Decorator):
        return "decorator"
    if isinstance(node, py_trees.composites.Composite):
        raise FigureError(
            f"node {node.name!r}: no drawing convention for a "
            f"{type(node).__name__} composite (Sequence, Selector, Parallel)"
        )
    return "condition" if isinstance(node, CONDITION_TYPES) else "action"


def _label(node, kind: str) -> str:
    glyph = GLYPHS.get(kind)
    return f"{glyph} {node.name}" if glyph else node.name


def _text_width_in(text: str, size_pt: float = FONT_PT, bold: bool = False) -> float:
    """Width of ``text`` set at ``size_pt`` points in the default font, inches (glyph advances)."""
    prop = FontProperties(size=size_pt, weight="bold" if bold else "normal")
    width, _, _ = text_to_path.get_text_width_height_descent(text, prop, ismath=False)
    return width / 72.0


def tree_graph(root: py_trees.behaviour.Behaviour) -> nx.DiGraph:
    """The tree as a DiGraph: nodes numbered in pre-order (the order of the text tree) with
    attributes ``kind``, ``label``, ``depth`` (layer, root 0) and ``width`` (inches, of the node as
    drawn); edges parent → child, children in order."""
    g = nx.DiGraph()

    def add(node, depth: int) -> int:
        n = g.number_of_nodes()
        kind = node_kind(node)
        label = _label(node, kind)
        width = _text_width_in(label, bold=kind == "action") + 2 * PAD_IN
        if kind == "condition":
            width *= 1.18  # an ellipse needs room around its text
        g.add_node(n, kind=kind, label=label, depth=depth, width=width)
        for child in node.children:
            g.add_edge(n, add(child, depth + 1))
        return n

    add(root, 0)
    return g


def tidy_layout(g: nx.DiGraph, root: int = 0) -> dict[int, tuple[float, float]]:
    """Node centres (inches) of a layered top-down layout: depth gives the layer, children keep
    their order from left to right and are centred under their parent, and each subtree is packed
    against its left neighbours as tightly as its contour at every layer allows — no two nodes of
    one layer closer than the gap, so subtrees never overlap."""

    def place(n: int) -> tuple[dict[int, float], dict[int, list[float]]]:
        # x of every node of n's subtree relative to n, and its contour: layer -> [left, right].
        half = g.nodes[n]["width"] / 2
        depth = g.nodes[n]["depth"]
        children = list(g.successors(n))
        if not children:
            return {n: 0.0}, {depth: [-half, half]}
        xs: dict[int, float] = {}
        contour: dict[int, list[float]] = {}
        offsets = []
        for c in children:
            cx, cc = place(c)
            shift = 0.0
            if contour:
                shift = max(
                    (contour[d][1] + GAP_IN - lr[0] for d, lr in cc.items() if d in contour),
                    default=0.0,
                )
            offsets.append(shift)
            for m, x in cx.items():
                xs[m] = x + shift
            for d, (left, right) in cc.items():
                if d in contour:
                    contour[d][1] = max(contour[d][1], right + shift)
                    contour[d][0] = min(contour[d][0], left + shift)
                else:
                    contour[d] = [left + shift, right + shift]
        centre = (offsets[0] + offsets[-1]) / 2
        xs = {m: x - centre for m, x in xs.items()}
        contour = {d: [left - centre, right - centre] for d, (left, right) in contour.items()}
        xs[n] = 0.0
        contour[depth] = [-half, half]
        return xs, contour

    xs, contour = place(root)
    left = min(lr[0] for lr in contour.values())
    return {n: (x - left + MARGIN_IN, -g.nodes[n]["depth"] * LAYER_IN) for n, x in xs.items()}


def tree_figure(
    root: py_trees.behaviour.Behaviour, path: str | Path, title: str | None = None
) -> TreeFigure:
    """Draw the tree under ``root`` into ``path`` (.png or .svg), top-down, one layer per depth.

    Sequences, selectors and parallels are boxes marked →, ? and ⇉; conditions ellipses; actions
    filled rectangles; each labelled with its node's name, with gid ``node-<kind>-<n>`` (n the
    node's pre-order position). The figure is sized from the layout (inches, at the text's point
    size), so big trees get big figures: prefer SVG for composites.
    """
    out = figure_path(path)
    g = tree_graph(root)
    pos = tidy_layout(g)
    depth = max(d for _, d in g.nodes(data="depth"))
    right = max(pos[n][0] + g.nodes[n]["width"] / 2 for n in g)
    width = right + MARGIN_IN
    title_in = 0.35 if title else 0.0
    height = depth * LAYER_IN + NODE_H_IN + 2 * MARGIN_IN + title_in
    fig = plt.figure(figsize=(width, height))
    ax = fig.add_axes((0.0, 0.0, 1.0, 1.0))
    ax.set_xlim(0.0, width)
    ax.set_ylim(-depth * LAYER_IN - NODE_H_IN / 2 - MARGIN_IN, NODE_H_IN / 2 + MARGIN_IN + title_in)
    ax.axis("off")
    if title:
        ax.text(
            MARGIN_IN,
            NODE_H_IN / 2 + MARGIN_IN + title_in / 2,
            title,
            fontsize=FONT_PT + 3,
            va="center",
            ha="left",
        )
    for a, b in g.edges:
        (xa, ya), (xb, yb) = pos[a], pos[b]
        ax.plot(
            [xa, xb],
            [ya - NODE_H_IN / 2, yb + NODE_H_IN / 2],
            color="#555555",
            lw=0.8,
            zorder=1,
            solid_capstyle="butt",
        )
    for n, attrs in g.nodes(data=True):
        _draw_node(ax, n, attrs, pos[n])
    dpi = min(PNG_DPI, MAX_PNG_PIXELS / max(width, height))
    _save(fig, out, dpi=dpi)
    counts = {k: 0 for k in NODE_KINDS}
    for _, kind in g.nodes(data="kind"):
        counts[kind] += 1
    return TreeFigure(
        out,
        counts["sequence"],
        counts["selector"],
        counts["parallel"],
        counts["decorator"],
        counts["condition"],
        counts["action"],
        depth,
        round(float(width), 3),
        round(float(height), 3),
    )


def _draw_node(ax, n: int, attrs: dict, centre: tuple[float, float]) -> None:
    x, y = centre
    w, h, kind = attrs["width"], NODE_H_IN, attrs["kind"]
    gid = f"node-{kind}-{n}"
    patch: Patch
    if kind == "condition":
        patch = Ellipse((x, y), w, h, fc="#fff2cc", ec="#bf9000", lw=0.9, zorder=2, gid=gid)
        weight, colour = "normal", "black"
    elif kind == "action":
        patch = Rectangle(
            (x - w / 2, y - h / 2), w, h, fc="#3d85c6", ec="#1c4587", lw=0.9, zorder=2, gid=gid
        )
        weight, colour = "bold", "white"
    else:
        patch = FancyBboxPatch(
            (x - w / 2, y - h / 2),
            w,
            h,
            boxstyle="round,pad=0,rounding_size=0.04",
            fc="#f3f3f3",
            ec="#333333",
            lw=1.1,
            zorder=2,
            gid=gid,
        )
        weight, colour = "normal", "black"
    ax.add_patch(patch)
    ax.text(
        x,
        y,
        attrs["label"],
        ha="center",
        va="center",
        fontsize=FONT_PT,
        fontweight=weight,
        color=colour,
        zorder=3,
        gid=f"{gid}-label",
    )
