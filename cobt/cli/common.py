"""What the commands share: argument types, sub-commands, the knowledge base of ``--kb``, and
the tables the commands print."""

from __future__ import annotations

import argparse
from importlib import import_module
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # the commands' modules import them: ``cobt --help`` needs neither
    import py_trees

    from ..knowledge_base import KnowledgeBase
    from ..skill import Skill


def kb(args: argparse.Namespace) -> KnowledgeBase:
    """The knowledge base of ``--kb`` (default: $COBT_KB or ./kb)."""
    from ..knowledge_base import KnowledgeBase

    return KnowledgeBase(args.kb)


def subcommands(sp: argparse.ArgumentParser, dest: str, metavar: str):
    """The required sub-commands of command ``sp`` (``cobt scene capture``), named in ``dest``."""
    sub = sp.add_subparsers(dest=dest, metavar=metavar)
    sub.required = True
    return sub


def subcommand(sub, name: str, fn, help_: str, description: str) -> argparse.ArgumentParser:
    """Sub-command ``name`` of :func:`subcommands` ``sub``, run by ``fn`` (see ``cobt.cli``)."""
    sp = sub.add_parser(name, help=help_, description=description)
    sp.set_defaults(fn=fn)
    return sp


def positive_int(text: str) -> int:
    try:
        v = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not an integer") from None
    if v < 1:
        raise argparse.ArgumentTypeError(f"{v} must be at least 1")
    return v


def bounded_float(text: str, noun: str, ok, outside: str) -> float:
    """``text`` as a number that ``ok`` accepts; else an argparse error naming ``noun`` (what the
    text is not) or ``outside`` (a format string of ``v``, the number out of range)."""
    try:
        v = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not {noun}") from None
    if not ok(v):
        raise argparse.ArgumentTypeError(outside.format(v=v))
    return v


def threshold(text: str) -> float:
    return bounded_float(
        text, "a number (metres)", lambda v: 0.001 <= v <= 0.5, "{v} m is outside 0.001–0.5 m"
    )


def metres(text: str) -> float:
    """A distance between 0 and 0.5 m (``--collision-distance``)."""
    return bounded_float(
        text, "a number (metres)", lambda v: 0.0 <= v <= 0.5, "{v} m is outside 0–0.5 m"
    )


def seeds(text: str) -> range:
    """``A-B`` (inclusive) or ``N`` as a range of seeds."""
    first, _, last = text.partition("-")
    try:
        lo, hi = int(first), int(last or first)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a seed range like 0-19 or 7") from None
    if hi < lo:
        raise argparse.ArgumentTypeError(f"{text!r}: the last seed {hi} is below the first {lo}")
    return range(lo, hi + 1)


def cell(d: dict) -> str:
    """Conditions as ``g=close, e=near`` in the order g, o, e; ``—`` for none."""
    return ", ".join(f"{v}={d[v]}" for v in ("g", "o", "e") if v in d) or "—"


def table(skill: Skill) -> str:
    rows = [("action", "pre", "eff", "relative object", "t (s)")]
    for a in skill.actions:
        rows.append(
            (
                f"{a.index} {a.label}",
                cell(a.pre),
                cell(a.eff),
                a.primitive.relative_object,
                f"{a.t_start:.2f}–{a.t_end:.2f}",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    for c in skill.conflicts:
        lines.append(f"conflict [{c.kind}] {c.message}")
    return "\n".join(lines)


def figures():
    """:mod:`cobt.figures`, imported when a picture is asked for (matplotlib is slow to load)."""
    return import_module("cobt.figures")


def plot(skill: Skill, path: str, quiet: bool = False, trace=None) -> None:
    """``--plot FILE``: the skill's demonstration, segmented and grounded, from the trace stored
    with it (``trace``, or the one it was just learned with), else re-read from its CSV."""
    drawn = figures().skill_figure(skill, path, trace)
    if not quiet:
        print(
            f"segmentation -> {drawn.path} ({drawn.actions} actions, {drawn.boundaries} "
            f"boundaries, {drawn.change_points} change points)"
        )


def draw_tree(root: py_trees.behaviour.Behaviour, path: str, title: str) -> None:
    """``--tree FILE``: the tree as a picture (for skills and composites)."""
    drawn = figures().tree_figure(root, path, title=title)
    print(f"tree -> {drawn.path} ({drawn.summary})")
