"""The knowledge base's vocabulary: the skill-scoped predicates every stored skill is described
by (``derived.lp``), which queries (:mod:`cobt.asp.query`) and composition
(:mod:`cobt.asp.composition`) read. Each is a predicate of the condition programs, or of the
skill's metadata, with the skill as its first argument.
"""

from __future__ import annotations

from collections.abc import Iterable

from clorm import (
    ConstantField,
    IntegerField,
    Predicate,
    combine_fields,
)

from .conditions import WhyChanged, WhyHoldsBefore, WhyNeededBy, WhyTaskGoal
from .solver import NameField, fact_lines


def _scoped(name: str, doc: str, **fields) -> type[Predicate]:
    """A predicate ``name(S, ...)``: the skill S, then ``fields`` in order (a skill-scoped copy of
    a condition program's predicate, or of the skill's metadata)."""
    namespace = {"__doc__": doc, "s": NameField, **fields, "Meta": type("Meta", (), {"name": name})}
    title = "".join(part.title() for part in name.split("_"))
    return type(f"Kb{title}", (Predicate,), namespace)


_WHY = combine_fields(
    [WhyHoldsBefore.Field, WhyChanged.Field, WhyNeededBy.Field, WhyTaskGoal.Field]
)

KbSkill = _scoped("skill", "skill(S): S is a skill in the knowledge base.")
KbTarget = _scoped("target", "target(S,O): skill S carries object O.", o=NameField)
KbGoal = _scoped("goal", "goal(S,O): skill S puts its target on (or in) object O.", o=NameField)
KbObject = _scoped("object", "object(S,O): object O was in skill S's demonstration.", o=NameField)
KbAction = _scoped("action", "action(S,A): A = 1..N are the actions of skill S.", a=IntegerField)
KbLabel = _scoped(
    "label",
    "label(S,A,L): action A of skill S is a reach, grasp, transport, place, release, retreat or move.",
    a=IntegerField,
    label=ConstantField,
)
KbStart = _scoped(
    "start",
    "start(S,A,K): action A of skill S runs from boundary K to boundary A.",
    a=IntegerField,
    k=IntegerField,
)
KbPre = _scoped(
    "pre",
    "pre(S,A,V,X): precondition V = X of action A of skill S.",
    a=IntegerField,
    v=ConstantField,
    x=ConstantField,
)
KbEff = _scoped(
    "eff",
    "eff(S,A,V,X): effect condition V = X of action A of skill S.",
    a=IntegerField,
    v=ConstantField,
    x=ConstantField,
)
KbRelativeObject = _scoped(
    "relative_object",
    "relative_object(S,A,O): the motion of action A of skill S is relative to object O.",
    a=IntegerField,
    o=NameField,
)
KbBoundary = _scoped(
    "boundary", "boundary(S,K): K = 0..N are the boundaries of skill S.", k=IntegerField
)
KbTime = _scoped(
    "time",
    "time(S,K,Ms): boundary K of skill S is at Ms milliseconds of its demonstration.",
    k=IntegerField,
    ms=IntegerField,
)
KbState = _scoped(
    "state",
    "state(S,K,V,X): V = X at boundary K of skill S; X = unknown when it is not known.",
    k=IntegerField,
    v=ConstantField,
    x=ConstantField,
)
KbDistance = _scoped(
    "distance",
    "distance(S,K,What,Mm): at boundary K of skill S, What (ee_target: end effector to target; "
    "target_goal: target to its goal position) measured Mm millimetres (rounded).",
    k=IntegerField,
    what=ConstantField,
    mm=IntegerField,
)
KbReason = _scoped(
    "reason",
    "reason(S,A,Role,V,X,Why): condition V = X of action A of skill S is there because Why (the "
    "Why terms of logic/explanations.lp).",
    a=IntegerField,
    role=ConstantField,
    v=ConstantField,
    x=ConstantField,
    why=_WHY,
)
KbConflict = _scoped(
    "conflict",
    "conflict(S,A,Kind): action A of skill S takes part in a conflict of Kind (livelock, "
    "no_change, goal_not_reached, flip_inside).",
    a=IntegerField,
    kind=ConstantField,
)
KbRepaired = _scoped("repaired", "repaired(S): skill S was repaired when it was learned.")
KbDropped = _scoped(
    "dropped",
    "dropped(S,A,V): a repair stopped checking the effect of action A of skill S on V.",
    a=IntegerField,
    v=ConstantField,
)

QUERY_SCHEMA = (
    KbSkill,
    KbTarget,
    KbGoal,
    KbObject,
    KbAction,
    KbLabel,
    KbStart,
    KbPre,
    KbEff,
    KbRelativeObject,
    KbBoundary,
    KbTime,
    KbState,
    KbDistance,
    KbReason,
    KbConflict,
    KbRepaired,
    KbDropped,
)
"""The predicates a knowledge-base query can use; every one is scoped by the skill S."""

DERIVED_HEADER = "% cobt derived facts, schema 1"
"""The first line of a skill's derived facts; another first line means a stale cache."""


def derived_text(facts: Iterable[Predicate]) -> str:
    """Skill-scoped facts (of :data:`QUERY_SCHEMA`) as ASP text: the header line, then a line
    per skill, action and boundary."""
    return fact_lines(facts, lambda f: isinstance(f, (KbAction, KbBoundary)), DERIVED_HEADER)
