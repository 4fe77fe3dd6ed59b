"""``cobt compose`` and ``cobt scene capture``, and what ``show``, ``explain`` and ``run`` do for a
composite skill."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from .. import composition
from ..composition import (
    CompositionError,
    components_table,
    compose_from_kb,
    composite_to_record,
    explanation_text,
    load_composite,
    load_scene,
    save_composite,
)
from ..knowledge_base import KnowledgeBase
from ..tree import render_text, to_btcpp_xml
from . import common


def cmd_compose(args: argparse.Namespace) -> int:
    """``cobt compose SCENE.json --name NAME``: compose, print, store."""
    kb = KnowledgeBase(args.kb)
    scene = load_scene(args.scene)
    composite = compose_from_kb(scene, args.name, kb, args.collision_distance)
    path = save_composite(kb, composite)
    if args.json:
        print(
            json.dumps(
                dict(composite_to_record(composite), stored=str(path), timing_s=composite.timing_s),
                indent=2,
            )
        )
        return 0
    t = composite.timing_s
    print(
        f"composed {composite.name!r} from {scene.source}: {len(composite.components)} skill(s) "
        f"for {len(scene.objects)} scene object(s), {len(kb.names())} skill(s) in the knowledge "
        f"base ({t['total'] * 1000:.0f} ms, logic {t['logic'] * 1000:.0f} ms) -> {path}"
    )
    print(components_table(composite))
    for s, o in composite.alternatives:
        print(f"note: {s} also carries {o}; not chosen (cobt explain {composite.name})")
    print()
    print(render_text(composite.tree()))
    return 0


def show(args: argparse.Namespace, kb: KnowledgeBase) -> int:
    """``cobt show NAME`` for a composite: its components and its tree."""
    if getattr(args, "plot", None):
        raise CompositionError(
            f"--plot draws one demonstration; {args.name!r} is a composite of "
            f"{', '.join(_component_names(kb, args.name))}: plot each of those"
        )
    if getattr(args, "tree", None):
        common.figures().figure_path(args.tree)
    composite = load_composite(kb, args.name)
    print(
        f"composite {composite.name}: {len(composite.components)} skill(s), composed from "
        f"{composite.scene.source or 'a goal scene'} ({composite.created})"
    )
    print(components_table(composite))
    print()
    root = composite.tree()
    print(render_text(root))
    if getattr(args, "xml", None):
        Path(args.xml).write_text(to_btcpp_xml(root, composite.name))
        print(f"BehaviorTree.CPP v4 XML -> {args.xml}")
    if getattr(args, "tree", None):
        common.draw_tree(
            root,
            args.tree,
            f"composite {composite.name}: {', '.join(s.name for s in composite.skills)}",
        )
    return 0


def explain(args: argparse.Namespace, kb: KnowledgeBase) -> int:
    """``cobt explain NAME`` for a composite: why this order and why each reference."""
    if getattr(args, "action", None) or getattr(args, "why_not", None):
        print(
            f"cobt: error: {args.name!r} is a composite skill: --action and --why-not apply to "
            f"its component skills ({', '.join(_component_names(kb, args.name))})",
            file=sys.stderr,
        )
        return 2
    composite = load_composite(kb, args.name)
    e = composition.explain(composite)
    print(json.dumps(e, indent=2) if args.json else explanation_text(e))
    return 0


def _component_names(kb: KnowledgeBase, name: str) -> list[str]:
    record, _ = kb.load_composite(name)
    return [str(k.get("skill")) for k in record.get("components", ())]
