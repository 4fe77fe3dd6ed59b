"""``cobt learn``, ``show``, ``skills``, ``conditions``, ``explain``, ``query``: the knowledge base
and the logic, no simulation."""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path
from typing import TYPE_CHECKING

from ..errors import CobtError
from . import common, imports

if TYPE_CHECKING:
    from ..knowledge_base import KnowledgeBase

# Each command imports what it runs: ``cobt learn`` loads neither the explanations nor the
# queries' engine, the composition or the services' protocol.


def cmd_learn(args: argparse.Namespace) -> int:
    from ..pipeline import learn_file
    from ..skill import skill_summary

    kb = common.kb(args)
    if args.plot:
        common.figures().figure_path(
            args.plot
        )  # a wrong suffix is refused before anything is stored
    if imports.is_recording(args.demo):  # a ROS bag or a CoBT pickle: imported first
        skill = imports.learn_recording(args, kb)
    else:
        skill = learn_file(
            args.demo,
            args.name,
            kb,
            args.target,
            args.goal,
            args.threshold,
            repair=getattr(args, "repair", False),
        )
    if args.plot:
        common.plot(skill, args.plot, quiet=args.json)
    for warning in skill.warnings:  # stderr: the --json output stays one document
        from ..services.protocol import printable

        print(f"cobt: warning: {printable(warning)}", file=sys.stderr)
    if args.json:
        print(json.dumps(dict(skill_summary(skill), stored=str(kb.path(skill.name))), indent=2))
        return 0
    print(
        f"learned {skill.name!r}: target {skill.target}, goal {skill.goal}, "
        f"{len(skill.actions)} actions from {skill.n_samples} samples "
        f"({skill.timing_s.get('total', 0) * 1000:.0f} ms) -> {kb.path(skill.name)}"
    )
    print(common.table(skill))
    if getattr(args, "repair", False) and (skill.repairs or skill.conflicts):
        from ..explain import repair_report

        print("\n" + repair_report(skill))
    if skill.conflicts:
        print(f"\n{len(skill.conflicts)} conflict(s): `cobt run` refuses this skill unless --force")
    return 0


def _composite(args: argparse.Namespace) -> KnowledgeBase | None:
    """The knowledge base when ``args.name`` names a composite skill (and no skill), else None."""
    kb = common.kb(args)
    return kb if args.name not in kb and kb.has_composite(args.name) else None


def cmd_show(args: argparse.Namespace) -> int:
    from ..tree import build_tree, render_text, to_btcpp_xml

    if (kb := _composite(args)) is not None:
        from . import compose

        return compose.show(args, kb)
    for option in ("plot", "tree"):
        if getattr(args, option, None):
            common.figures().figure_path(getattr(args, option))
    kb = common.kb(args)
    skill = kb.load(args.name)
    print(f"skill {skill.name}: target {skill.target}, goal {skill.goal}, from {skill.source}")
    print("states at the boundaries: " + " ".join(str(s) for s in skill.states))
    print()
    print(common.table(skill))
    print()
    root = build_tree(skill)
    print(render_text(root))
    if args.xml:
        Path(args.xml).write_text(to_btcpp_xml(root, skill.name))
        print(f"BehaviorTree.CPP v4 XML -> {args.xml}")
    if args.tree:
        common.draw_tree(root, args.tree, f"skill {skill.name}: {skill.target} → {skill.goal}")
    if args.plot:
        common.plot(skill, args.plot, trace=kb.trace(args.name))
    return 0


def cmd_conditions(args: argparse.Namespace) -> int:
    from ..conditions import conditions_to_json, derive_conditions, format_table, load_states_json

    states = load_states_json(args.states)
    cs = derive_conditions(states)
    if args.json:
        print(json.dumps(conditions_to_json(cs), indent=2))
    else:
        print(format_table(cs))
    return 0


def cmd_explain(args: argparse.Namespace) -> int:
    """``cobt explain NAME [--action K] [--why-not ATOM] [--json]``: a skill's or a composite's."""
    from .. import explain as explanations

    if (kb := _composite(args)) is not None:
        from . import compose

        return compose.explain(args, kb)
    skill = common.kb(args).load(args.name)
    if args.why_not is not None:
        answer: explanations.WhyNotAnswer | explanations.SkillExplanation = explanations.why_not(
            skill, args.why_not
        )
    else:
        answer = explanations.explain(skill, args.action)
    print(json.dumps(answer.as_dict(), indent=2) if args.json else answer.text())
    return 0


def cmd_query(args: argparse.Namespace) -> int:
    """``cobt query QUERY [--kb DIR] [--json]``."""
    from ..query import query

    # In this process: the directives are refused and the answers capped; time and memory are
    # the user's own (Ctrl-C). The planner runs every query in its sandbox's worker processes.
    answers = query(common.kb(args), args.query, isolated=False)
    print(json.dumps(answers.as_dict(), indent=2) if args.json else answers.text())
    return 0


def cmd_skills(args: argparse.Namespace) -> int:
    """``cobt skills [--delete NAME | --history NAME | --rollback NAME VERSION]``."""
    kb = common.kb(args)
    if args.delete:
        return _delete(kb, args.delete)
    if args.history:
        return _history(kb, args.history)
    if args.rollback:
        name, version = args.rollback
        was = _current_version(kb, name)
        path = kb.rollback(name, version)
        print(f"{kb.kind(name)} {name!r}: current version is now {version} (was {was}) -> {path}")
        return 0
    names, composites = kb.names(), kb.composite_names()
    if not names and not composites:
        print(f"no skills in {kb.root}")
        return 0
    for n in names:
        try:
            s = kb.load(n)
            flag = f"  {len(s.conflicts)} conflict(s)" if s.conflicts else ""
            print(f"{n:<24} {s.target} -> {s.goal}  {len(s.actions)} actions  {s.source}{flag}")
        except CobtError as exc:
            print(f"{n:<24} UNREADABLE: {exc}")
    for n in composites:
        print(f"{n:<24} composite")
    return 0


def _current_version(kb: KnowledgeBase, name: str) -> str:
    return next((v.version for v in kb.history(name) if v.current), "none")


def _delete(kb: KnowledgeBase, name: str) -> int:
    from ..knowledge_base import check_name

    check_name(name)
    kind = kb.kind(name)
    if kind is None:
        kb.delete(name)  # raises: names the stored skills
    n, folder = len(kb.history(name)), kb.folder(name)
    if kind == "composite":
        kb.delete_composite(name)
    else:
        kb.delete(name)
    print(f"deleted {kind} {name!r} and its {n} stored version(s): removed {folder}")
    return 0


def _history(kb: KnowledgeBase, name: str) -> int:
    versions = kb.history(name)
    print(
        f"{kb.kind(name)} {name!r} in {kb.root}: {len(versions)} version(s), oldest first "
        "(* = current)"
    )
    rows = [("", "version", "created", "actions", "source", "sha256")]
    for v in versions:
        rows.append(
            (
                "*" if v.current else "",
                v.version,
                v.created,
                str(v.n_actions),
                f"UNREADABLE: {v.problem}" if v.problem else v.source,
                v.sha256[:12],
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    for r in rows:
        print("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip())
    print(f"make an older version current: cobt skills --rollback {name} VERSION")
    return 0


def cmd_tree_import(args: argparse.Namespace) -> int:
    """``cobt tree import SKILL FILE.xml --name NEW``: an edited tree stored as a new skill."""
    from ..btcpp import import_tree, imported_skill  # BT.CPP's bindings only when asked for
    from ..tree import build_tree, render_text

    kb = common.kb(args)
    skill = kb.load(args.skill)
    path = Path(args.xml)
    try:
        text = path.read_text()
    except OSError as exc:
        print(f"cobt: error: cannot read {path}: {exc.strerror}", file=sys.stderr)
        return 2
    spec = import_tree(skill, text, str(path))
    # the same demonstration and boundaries: the new skill draws the original's figure
    new = dataclasses.replace(
        imported_skill(skill, spec, args.name, str(path)), trace=kb.trace(args.skill)
    )
    stored = kb.save(new)
    print(f"imported the tree of {path} over skill {skill.name!r} as {new.name!r} -> {stored}")
    print(render_text(build_tree(new)))
    return 0
