"""Queries (design §8): the knowledge base asked in ASP, over the facts of every skill at once
("which skills close the gripper near the drawer?").

Every skill is described by skill-scoped facts (:data:`cobt.asp.QUERY_SCHEMA`, documented in
``kb/README.md``): its roles, actions, labels, conditions, relative objects, boundary states,
measured distances, the reasons of its conditions and its conflicts. They are derived once, when
the skill is saved, into ``derived.lp`` next to its ``skill.json``; a query reads those files
only (a skill stored without one, or with one of an older schema, is derived at query time).

A query is a user's program: it runs in a worker process under time, memory, answer and size
limits, and may not read files or run scripts (:mod:`cobt.sandbox`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from . import asp
from .asp import QueryError
from .conditions import CONFLICT_KINDS
from .grounding import VARIABLES
from .sandbox import QueryLimits, QuerySandbox, run_query_limited
from .skill import Skill

if TYPE_CHECKING:
    from .knowledge_base import KnowledgeBase

__all__ = [
    "DERIVED_FILE",
    "QueryError",
    "QueryLimits",
    "Answers",
    "skill_facts",
    "derived_facts",
    "query",
]

DERIVED_FILE = "derived.lp"
"""The name of a skill's derived facts in its knowledge-base directory."""


def skill_facts(skill: Skill) -> tuple[asp.Predicate, ...]:
    """The skill-scoped facts of ``skill`` (:data:`cobt.asp.QUERY_SCHEMA`), in a readable order.

    The reasons are derived again from the skill's stored facts, so they are the ones
    ``cobt explain`` gives.
    """
    s = skill.name
    facts: list[asp.Predicate] = [
        asp.KbSkill(s=s),
        asp.KbTarget(s=s, o=skill.target),
        asp.KbGoal(s=s, o=skill.goal),
    ]
    facts += [asp.KbObject(s=s, o=o) for o in skill.objects]
    if skill.repairs:
        facts.append(asp.KbRepaired(s=s))
        facts += [asp.KbDropped(s=s, a=a, v=v) for r in skill.repairs for a, v in r.drops]
    role_order = {"pre": 0, "eff": 1}
    reasons = sorted(
        asp.solve_conditions(texts=[skill.facts]).reasons,
        key=lambda r: (r.a, role_order[str(r.role)], VARIABLES.index(str(r.v)), str(r.why)),
    )
    conflicts = sorted(
        {(a, c.kind) for c in skill.conflicts for a in c.actions},
        key=lambda ak: (ak[0], CONFLICT_KINDS.index(ak[1])),
    )
    for a in skill.actions:
        i = a.index
        facts += [
            asp.KbAction(s=s, a=i),
            asp.KbLabel(s=s, a=i, label=a.label),
            asp.KbStart(s=s, a=i, k=i - 1),
            asp.KbRelativeObject(s=s, a=i, o=a.primitive.relative_object),
        ]
        facts += [asp.KbPre(s=s, a=i, v=v, x=x) for v, x in a.pre.items()]
        facts += [asp.KbEff(s=s, a=i, v=v, x=x) for v, x in a.eff.items()]
        facts += [asp.KbConflict(s=s, a=i, kind=kind) for action, kind in conflicts if action == i]
        facts += [
            asp.KbReason(s=s, a=i, role=r.role, v=r.v, x=r.x, why=r.why)
            for r in reasons
            if r.a == i
        ]
    m = skill.measurements
    for k, state in enumerate(skill.states):
        facts += [asp.KbBoundary(s=s, k=k), asp.KbTime(s=s, k=k, ms=round(skill.times[k] * 1000))]
        facts += [asp.KbState(s=s, k=k, v=v, x=state.value(v) or asp.UNKNOWN) for v in VARIABLES]
        if m is not None:
            facts += [
                asp.KbDistance(s=s, k=k, what="ee_target", mm=round(m.ee_target[k] * 1000)),
                asp.KbDistance(s=s, k=k, what="target_goal", mm=round(m.target_goal[k] * 1000)),
            ]
    return tuple(facts)


def derived_facts(skill: Skill) -> str:
    """``derived.lp``: the skill-scoped facts of ``skill`` as ASP text (what the KB caches)."""
    return asp.derived_text(skill_facts(skill))


@dataclass(frozen=True)
class Answers:
    """The answers to one query over ``skills`` skills (see :func:`cobt.asp.run_query`)."""

    query: str
    skills: int
    tables: tuple[asp.QueryTable, ...]
    warnings: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "query": self.query,
            "skills": self.skills,
            "answers": [
                {
                    "predicate": t.predicate,
                    "columns": list(t.columns),
                    "rows": [list(r) for r in t.rows],
                }
                for t in self.tables
            ],
            "warnings": list(self.warnings),
        }

    def text(self) -> str:
        lines = []
        for table in self.tables:
            if table.predicate is not None:
                lines.append(f"{table.predicate}:")
            if not table.columns:
                lines.append("yes" if table.rows else "no")
                continue
            if not table.rows:
                lines.append(f"no answers (over {self.skills} skills)")
                continue
            cells = [table.columns, *((str(v) for v in r) for r in table.rows)]
            rows = [tuple(r) for r in cells]
            widths = [max(len(r[i]) for r in rows) for i in range(len(table.columns))]
            out = [
                "  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)).rstrip() for r in rows
            ]
            out.insert(1, "  ".join("-" * w for w in widths))
            lines += out
            lines.append(f"({len(table.rows)} answer{'s' if len(table.rows) != 1 else ''})")
        if not self.tables:
            lines.append(f"no answers (over {self.skills} skills)")
        lines += [f"warning: {w}" for w in self.warnings]
        return "\n".join(lines)


def query(
    kb: KnowledgeBase,
    text: str,
    *,
    limits: QueryLimits | None = None,
    sandbox: QuerySandbox | None = None,
    isolated: bool = True,
) -> Answers:
    """Answer ``text`` (an atom pattern or an ASP program) over every skill in ``kb``.

    The query runs in a worker process of ``sandbox`` (default: the process's shared one,
    :func:`cobt.sandbox.default_sandbox`) under ``limits`` (default: the sandbox's). With
    ``isolated=False`` it runs in this process: its directives are checked and its answers
    capped at ``limits.max_rows``, but nothing bounds its time or memory (tests, trusted text).

    Raises:
        QueryError: the query uses a directive a query may not use, is malformed (clingo's
            message), has no answer set, or exceeds a limit (named in the message).
        KnowledgeBaseError: a skill without cached facts cannot be loaded.
    """
    texts = list(_derived_texts(kb, kb.names()))
    if isolated:
        found = run_query_limited(text, texts, limits, sandbox=sandbox)
    else:
        found = asp.run_query(text, texts, max_rows=(limits or QueryLimits()).max_rows)
    return Answers(text, len(texts), found.tables, found.warnings)


def _derived_texts(kb: KnowledgeBase, names: Sequence[str]) -> Iterable[str]:
    for name in names:
        path: Path = kb.path(name) / DERIVED_FILE
        try:
            text = path.read_text(encoding="utf-8")
        except FileNotFoundError:
            text = ""
        if not text.startswith(asp.DERIVED_HEADER + "\n"):
            text = derived_facts(kb.load(name))
        yield text
