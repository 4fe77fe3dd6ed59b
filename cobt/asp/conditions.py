"""The condition programs' vocabulary (``logic/conditions.lp``, ``conflicts.lp``,
``explanations.lp``, ``repairs.lp``, ``why_not.lp``, ``output.lp``): their input predicates, written
here from grounded states, and their output predicates, read back as typed atoms.

Unknown values (``None`` in a :class:`~cobt.grounding.GroundedState`) are written as the absence
of a ``holds/3`` (or ``inside/4``) fact; the programs read them back as the constant ``unknown``.

Long because it declares every input and output predicate of the six condition programs, one small class each.
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import cast

from clorm import (
    ConstantField,
    IntegerField,
    Predicate,
    StringField,
    combine_fields,
    field,
    unify,
)

from cobt.grounding import VARIABLES, GroundedState

from .solver import fact_lines, milliseconds, solve, solve_optimal, typed

CONDITION_PROGRAMS = ("conditions.lp", "conflicts.lp", "explanations.lp", "output.lp")
"""The programs that derive conditions, conflicts and reasons, in load order."""

WHY_NOT_PROGRAMS = ("conditions.lp", "why_not.lp", "output.lp")
"""The programs that say why a condition is absent, in load order."""

REPAIR_PROGRAMS = ("conditions.lp", "conflicts.lp", "repairs.lp", "output.lp")
"""The programs that find the smallest repairs (an optimisation), in load order."""


# --- input predicates (written by this module) -----------------------------------------------
# Each field is annotated with the Python type of its value and defined by its clorm field
# (``k: int = field(IntegerField)``): clorm reads the field, mypy the type of the atoms read back.


class Boundary(Predicate):
    """boundary(K): K = 0..N are the boundaries of the demonstration."""

    k: int = field(IntegerField)

    class Meta:
        name = "boundary"


class Variable(Predicate):
    """variable(V): a state variable (g, o, e)."""

    v: str = field(ConstantField)

    class Meta:
        name = "variable"


class Holds(Predicate):
    """holds(K,V,X): V has the known value X at boundary K."""

    k: int = field(IntegerField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)

    class Meta:
        name = "holds"


class Time(Predicate):
    """time(K,Ms): boundary K is at Ms milliseconds of the demonstration."""

    k: int = field(IntegerField)
    ms: int = field(IntegerField)

    class Meta:
        name = "time"


class Sample(Predicate):
    """sample(A,S): S = 1..M are the interior samples of segment A (boundary A-1 to A)."""

    a: int = field(IntegerField)
    s: int = field(IntegerField)

    class Meta:
        name = "sample"


class Inside(Predicate):
    """inside(A,S,V,X): V has the known value X at interior sample S of segment A."""

    a: int = field(IntegerField)
    s: int = field(IntegerField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)

    class Meta:
        name = "inside"


class Drop(Predicate):
    """drop(A,V): the effect condition of action A on V is not checked (input or repair)."""

    a: int = field(IntegerField)
    v: str = field(ConstantField)

    class Meta:
        name = "drop"


class Merge(Predicate):
    """merge(K): boundary K is dropped, the actions meeting at K become one (a repair)."""

    k: int = field(IntegerField)

    class Meta:
        name = "merge"


class Accept(Predicate):
    """accept(A,V): the flip of V inside action A is a retry of A's own change (a repair)."""

    a: int = field(IntegerField)
    v: str = field(ConstantField)

    class Meta:
        name = "accept"


class Target(Predicate):
    """target(Name): the object carried in the demonstration."""

    name: str = field(StringField)

    class Meta:
        name = "target"


class Goal(Predicate):
    """goal(Name): the object the target ends up nearest to."""

    name: str = field(StringField)

    class Meta:
        name = "goal"


# --- output predicates (shown by logic/output.lp) --------------------------------------------


class Action(Predicate):
    """action(A): A is an action (named by the boundary it ends at)."""

    a: int = field(IntegerField)

    class Meta:
        name = "action"


class Start(Predicate):
    """start(A,K): action A starts at boundary K."""

    a: int = field(IntegerField)
    k: int = field(IntegerField)

    class Meta:
        name = "start"


class Pre(Predicate):
    """pre(A,V,X): precondition V = X of action A."""

    a: int = field(IntegerField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)

    class Meta:
        name = "pre"


class Eff(Predicate):
    """eff(A,V,X): effect condition V = X of action A."""

    a: int = field(IntegerField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)

    class Meta:
        name = "eff"


class Entails(Predicate):
    """entails(V,Y,X): a condition V = X is satisfied while V has the value Y (the domain
    knowledge of conditions.lp: o = on_goal entails o = near)."""

    v: str = field(ConstantField)
    y: str = field(ConstantField)
    x: str = field(ConstantField)

    class Meta:
        name = "entails"


class TaskGoal(Predicate):
    """task_goal(V,G): the task aims at V = G (the target object on its goal)."""

    v: str = field(ConstantField)
    g: str = field(ConstantField)

    class Meta:
        name = "task_goal"


class Livelock(Predicate):
    """livelock(A,V,X,Y): the next action changes A's effect V = X to Y, not entailing X."""

    a: int = field(IntegerField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)
    y: str = field(ConstantField)

    class Meta:
        name = "livelock"


class NoChange(Predicate):
    """no_change(A): action A changes no variable."""

    a: int = field(IntegerField)

    class Meta:
        name = "no_change"


class GoalNotReached(Predicate):
    """goal_not_reached(A,V,X): the last action A ends with V = X, short of the task goal."""

    a: int = field(IntegerField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)

    class Meta:
        name = "goal_not_reached"


class FlipInside(Predicate):
    """flip_inside(A,V,X,Y): inside action A, V goes from X to Y and back to X."""

    a: int = field(IntegerField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)
    y: str = field(ConstantField)

    class Meta:
        name = "flip_inside"


class WhyHoldsBefore(Predicate):
    """holds_before(K): the value holds at boundary K, where the action starts."""

    k: int = field(IntegerField)

    class Meta:
        name = "holds_before"


class WhyChanged(Predicate):
    """changed(F,K0,K1): the variable changed from F to the value between boundaries K0 and K1."""

    previous: str = field(ConstantField)
    k0: int = field(IntegerField)
    k1: int = field(IntegerField)

    class Meta:
        name = "changed"


class WhyNeededBy(Predicate):
    """needed_by(B): the next action B needs the value and does not change it."""

    b: int = field(IntegerField)

    class Meta:
        name = "needed_by"


class WhyTaskGoal(Predicate):
    """task_goal: the value is the target's final relation, the task goal."""

    class Meta:
        name = "task_goal"


class Reason(Predicate):
    """reason(A,Role,V,X,Why): condition V = X (Role pre or eff) of action A is there because Why."""

    a: int = field(IntegerField)
    role: str = field(ConstantField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)
    why: WhyHoldsBefore | WhyChanged | WhyNeededBy | WhyTaskGoal = field(
        combine_fields(
            [WhyHoldsBefore.Field, WhyChanged.Field, WhyNeededBy.Field, WhyTaskGoal.Field]
        )
    )

    class Meta:
        name = "reason"


class Ask(Predicate):
    """ask(A,Role,V,X): the condition V = X (Role pre or eff) of action A, asked why not."""

    a: int = field(IntegerField)
    role: str = field(ConstantField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)

    class Meta:
        name = "ask"


class WhyNotPresent(Predicate):
    """present: the asked condition is there after all."""

    class Meta:
        name = "present"


class WhyNotNoAction(Predicate):
    """no_action(N): the asked action is not one of the actions 1..N."""

    n: int = field(IntegerField)

    class Meta:
        name = "no_action"


class WhyNotEntailedBy(Predicate):
    """entailed_by(Y): the action has the condition V = Y instead, which entails V = X."""

    y: str = field(ConstantField)

    class Meta:
        name = "entailed_by"


class WhyNotStartsOther(Predicate):
    """starts_other(K,Y): V = Y (maybe unknown) at boundary K, where the action starts."""

    k: int = field(IntegerField)
    y: str = field(ConstantField)

    class Meta:
        name = "starts_other"


class WhyNotEndsOther(Predicate):
    """ends_other(K,Y): V = Y (maybe unknown) at boundary K, where the action ends."""

    k: int = field(IntegerField)
    y: str = field(ConstantField)

    class Meta:
        name = "ends_other"


class WhyNotDropped(Predicate):
    """dropped: a repair stopped checking the action's effect on V."""

    class Meta:
        name = "dropped"


class WhyNotUnchanged(Predicate):
    """unchanged(K): V = X already holds at boundary K, where the action starts."""

    k: int = field(IntegerField)

    class Meta:
        name = "unchanged"


class WhyNotLast(Predicate):
    """last: the action is the last one; no next action needs V = X."""

    class Meta:
        name = "last"


class WhyNotNextChanges(Predicate):
    """next_changes(B,Y): the next action B changes V, to Y."""

    b: int = field(IntegerField)
    y: str = field(ConstantField)

    class Meta:
        name = "next_changes"


class WhyNotNotLast(Predicate):
    """not_last(B): V is the task goal's variable but action B follows."""

    b: int = field(IntegerField)

    class Meta:
        name = "not_last"


class WhyNotGoalOn(Predicate):
    """goal_on(W): the task goal is on variable W, not on V."""

    w: str = field(ConstantField)

    class Meta:
        name = "goal_on"


WHY_NOT_KINDS = (
    WhyNotPresent,
    WhyNotNoAction,
    WhyNotEntailedBy,
    WhyNotStartsOther,
    WhyNotEndsOther,
    WhyNotDropped,
    WhyNotUnchanged,
    WhyNotLast,
    WhyNotNextChanges,
    WhyNotNotLast,
    WhyNotGoalOn,
)
"""The Why terms of why_not/5, in the order logic/why_not.lp lists them."""


class WhyNot(Predicate):
    """why_not(A,Role,V,X,Why): the asked condition V = X of action A is absent because Why."""

    a: int = field(IntegerField)
    role: str = field(ConstantField)
    v: str = field(ConstantField)
    x: str = field(ConstantField)
    # one of WHY_NOT_KINDS
    why: Predicate = field(combine_fields([kind.Field for kind in WHY_NOT_KINDS]))

    class Meta:
        name = "why_not"


CONDITION_OUTPUT = (
    Action,
    Start,
    Pre,
    Eff,
    Livelock,
    NoChange,
    GoalNotReached,
    FlipInside,
    Reason,
    Entails,
    TaskGoal,
)


@dataclass(frozen=True)
class RepairAtoms:
    """The edits of one optimal model of :data:`REPAIR_PROGRAMS` and the retries it accepts,
    each tuple sorted."""

    merges: tuple[Merge, ...]
    drops: tuple[Drop, ...]
    accepts: tuple[Accept, ...] = ()


@dataclass(frozen=True)
class ConditionAtoms:
    """The typed atoms of one solve of :data:`CONDITION_PROGRAMS`, each tuple sorted."""

    starts: tuple[Start, ...]
    pre: tuple[Pre, ...]
    eff: tuple[Eff, ...]
    livelock: tuple[Livelock, ...]
    no_change: tuple[NoChange, ...]
    goal_not_reached: tuple[GoalNotReached, ...]
    flip_inside: tuple[FlipInside, ...]
    reasons: tuple[Reason, ...]
    entails: tuple[Entails, ...] = ()
    task_goal: tuple[TaskGoal, ...] = ()


# --- conditions ------------------------------------------------------------------------------


def condition_facts(
    states: Sequence[GroundedState],
    times: Sequence[float] | None = None,
    inside: Sequence[Sequence[GroundedState]] | None = None,
    *,
    target: str | None = None,
    goal: str | None = None,
    drops: Iterable[tuple[int, str]] = (),
) -> tuple[Predicate, ...]:
    """The input facts of :data:`CONDITION_PROGRAMS`, in a stable, readable order.

    Args:
        states: the grounded state at boundaries 0..N (already validated).
        times: boundary times in seconds (written as integer milliseconds), or None.
        inside: ``inside[a-1]`` = the interior samples of segment a, in time order, or None.
        target, goal: object names, recorded for the knowledge base only.
        drops: (action, variable) effect conditions not to check (an applied repair).
    """
    facts: list[Predicate] = [Variable(v=v) for v in VARIABLES]
    if target is not None:
        facts.append(Target(name=target))
    if goal is not None:
        facts.append(Goal(name=goal))
    facts.extend(Drop(a=a, v=v) for a, v in drops)
    for k, state in enumerate(states):
        if inside is not None and k > 0:
            for s, sample in enumerate(inside[k - 1], start=1):
                facts.append(Sample(a=k, s=s))
                facts.extend(
                    Inside(a=k, s=s, v=v, x=x)
                    for v in VARIABLES
                    if (x := sample.value(v)) is not None
                )
        facts.append(Boundary(k=k))
        if times is not None:
            facts.append(Time(k=k, ms=milliseconds(times[k])))
        facts.extend(Holds(k=k, v=v, x=x) for v in VARIABLES if (x := state.value(v)) is not None)
    return tuple(facts)


def facts_text(facts: Iterable[Predicate]) -> str:
    """The facts as ASP text: a line per boundary (with its time), a line per segment interior."""
    return fact_lines(
        facts, lambda f: isinstance(f, Boundary) or (isinstance(f, Sample) and f.s == 1)
    )


def solve_conditions(facts: Iterable[Predicate] = (), texts: Sequence[str] = ()) -> ConditionAtoms:
    """Derive conditions, conflicts and reasons from :func:`condition_facts` output, or from
    the same facts as ASP text (``texts``: a skill's stored ``facts.lp``)."""
    atoms = typed(solve(CONDITION_PROGRAMS, facts, texts=texts), CONDITION_OUTPUT)
    return ConditionAtoms(
        starts=atoms[Start],
        pre=atoms[Pre],
        eff=atoms[Eff],
        livelock=atoms[Livelock],
        no_change=atoms[NoChange],
        goal_not_reached=atoms[GoalNotReached],
        flip_inside=atoms[FlipInside],
        reasons=atoms[Reason],
        entails=atoms[Entails],
        task_goal=atoms[TaskGoal],
    )


def solve_repairs(facts: Iterable[Predicate]) -> tuple[RepairAtoms, ...]:
    """The edits of every smallest repair of :func:`condition_facts` output (empty: none)."""
    repairs = []
    for symbols in solve_optimal(REPAIR_PROGRAMS, facts):
        edits = unify([Merge, Drop, Accept], symbols, ordered=True)
        repairs.append(
            RepairAtoms(
                merges=tuple(sorted(e for e in edits if isinstance(e, Merge))),
                drops=tuple(sorted(e for e in edits if isinstance(e, Drop))),
                accepts=tuple(sorted(e for e in edits if isinstance(e, Accept))),
            )
        )
    return tuple(repairs)


def solve_why_not(asked: Ask, texts: Sequence[str]) -> tuple[WhyNot, ...]:
    """Why the ``asked`` condition is absent, over condition facts given as ASP text (a skill's
    stored ``facts.lp``); sorted, at least one."""
    symbols = solve(WHY_NOT_PROGRAMS, [asked], texts=texts)
    # unify() is typed as returning Predicate facts; with [WhyNot] every fact is a WhyNot.
    return tuple(sorted(cast("Iterable[WhyNot]", unify([WhyNot], symbols))))
