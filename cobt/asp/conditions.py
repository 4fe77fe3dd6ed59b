"""The condition programs' vocabulary (``logic/conditions.lp``, ``conflicts.lp``,
``explanations.lp``, ``repairs.lp``, ``why_not.lp``, ``output.lp``): their input predicates, written
here from grounded states, and their output predicates, read back as typed atoms.

Unknown values (``None`` in a :class:`~cobt.grounding.GroundedState`) are written as the absence
of a ``holds/3`` (or ``inside/4``) fact; the programs read them back as the constant ``unknown``.

Long because it declares every input and output predicate of the six condition programs, one small class each.
"""

from __future__ import annotations

import contextlib
import contextvars
from collections.abc import Iterable, Iterator, Sequence
from dataclasses import dataclass
from typing import cast

from clorm import ConstantStr, Predicate, combine_fields, field, unify

from cobt.grounding import VARIABLES, GroundedState

from .solver import fact_lines, milliseconds, solve, solve_optimal, typed_record

CONDITION_PROGRAMS = ("conditions.lp", "conflicts.lp", "explanations.lp", "output.lp")
"""The programs that derive conditions, conflicts and reasons, in load order."""

WHY_NOT_PROGRAMS = ("conditions.lp", "why_not.lp", "output.lp")
"""The programs that say why a condition is absent, in load order."""

REPAIR_PROGRAMS = ("conditions.lp", "conflicts.lp", "repairs.lp", "output.lp")
"""The programs that find the smallest repairs (an optimisation), in load order."""


# --- input predicates (written by this module) -----------------------------------------------
# clorm infers each field from its annotation (``int`` an integer, ``ConstantStr`` a constant,
# ``str`` a string, a union of predicates one of those terms), the type mypy sees on the atoms
# read back; ``name=`` is the predicate's name in the programs.


class Boundary(Predicate, name="boundary"):
    """boundary(K): K = 0..N are the boundaries of the demonstration."""

    k: int


class Variable(Predicate, name="variable"):
    """variable(V): a state variable (g, o, e)."""

    v: ConstantStr


class Holds(Predicate, name="holds"):
    """holds(K,V,X): V has the known value X at boundary K."""

    k: int
    v: ConstantStr
    x: ConstantStr


class Time(Predicate, name="time"):
    """time(K,Ms): boundary K is at Ms milliseconds of the demonstration."""

    k: int
    ms: int


class Sample(Predicate, name="sample"):
    """sample(A,S): S = 1..M are the interior samples of segment A (boundary A-1 to A)."""

    a: int
    s: int


class Inside(Predicate, name="inside"):
    """inside(A,S,V,X): V has the known value X at interior sample S of segment A."""

    a: int
    s: int
    v: ConstantStr
    x: ConstantStr


class Drop(Predicate, name="drop"):
    """drop(A,V): the effect condition of action A on V is not checked (input or repair)."""

    a: int
    v: ConstantStr


class Merge(Predicate, name="merge"):
    """merge(K): boundary K is dropped, the actions meeting at K become one (a repair)."""

    k: int


class Accept(Predicate, name="accept"):
    """accept(A,V): the flip of V inside action A is a retry of A's own change (a repair)."""

    a: int
    v: ConstantStr


class Target(Predicate, name="target"):
    """target(Name): the object carried in the demonstration."""

    name: str


class Goal(Predicate, name="goal"):
    """goal(Name): the object the target ends up nearest to."""

    name: str


# --- output predicates (shown by logic/output.lp) --------------------------------------------


class Action(Predicate, name="action"):
    """action(A): A is an action (named by the boundary it ends at)."""

    a: int


class Start(Predicate, name="start"):
    """start(A,K): action A starts at boundary K."""

    a: int
    k: int


class Pre(Predicate, name="pre"):
    """pre(A,V,X): precondition V = X of action A."""

    a: int
    v: ConstantStr
    x: ConstantStr


class Eff(Predicate, name="eff"):
    """eff(A,V,X): effect condition V = X of action A."""

    a: int
    v: ConstantStr
    x: ConstantStr


class Entails(Predicate, name="entails"):
    """entails(V,Y,X): a condition V = X is satisfied while V has the value Y (the domain
    knowledge of conditions.lp: o = on_goal entails o = near)."""

    v: ConstantStr
    y: ConstantStr
    x: ConstantStr


class TaskGoal(Predicate, name="task_goal"):
    """task_goal(V,G): the task aims at V = G (the target object on its goal)."""

    v: ConstantStr
    g: ConstantStr


class Livelock(Predicate, name="livelock"):
    """livelock(A,V,X,Y): the next action changes A's effect V = X to Y, not entailing X."""

    a: int
    v: ConstantStr
    x: ConstantStr
    y: ConstantStr


class NoChange(Predicate, name="no_change"):
    """no_change(A): action A changes no variable."""

    a: int


class GoalNotReached(Predicate, name="goal_not_reached"):
    """goal_not_reached(A,V,X): the last action A ends with V = X, short of the task goal."""

    a: int
    v: ConstantStr
    x: ConstantStr


class FlipInside(Predicate, name="flip_inside"):
    """flip_inside(A,V,X,Y): inside action A, V goes from X to Y and back to X."""

    a: int
    v: ConstantStr
    x: ConstantStr
    y: ConstantStr


class WhyHoldsBefore(Predicate, name="holds_before"):
    """holds_before(K): the value holds at boundary K, where the action starts."""

    k: int


class WhyChanged(Predicate, name="changed"):
    """changed(F,K0,K1): the variable changed from F to the value between boundaries K0 and K1."""

    previous: ConstantStr
    k0: int
    k1: int


class WhyNeededBy(Predicate, name="needed_by"):
    """needed_by(B): the next action B needs the value and does not change it."""

    b: int


class WhyTaskGoal(Predicate, name="task_goal"):
    """task_goal: the value is the target's final relation, the task goal."""


class Reason(Predicate, name="reason"):
    """reason(A,Role,V,X,Why): condition V = X (Role pre or eff) of action A is there because Why."""

    a: int
    role: ConstantStr
    v: ConstantStr
    x: ConstantStr
    why: WhyHoldsBefore | WhyChanged | WhyNeededBy | WhyTaskGoal


class Ask(Predicate, name="ask"):
    """ask(A,Role,V,X): the condition V = X (Role pre or eff) of action A, asked why not."""

    a: int
    role: ConstantStr
    v: ConstantStr
    x: ConstantStr


class WhyNotPresent(Predicate, name="present"):
    """present: the asked condition is there after all."""


class WhyNotNoAction(Predicate, name="no_action"):
    """no_action(N): the asked action is not one of the actions 1..N."""

    n: int


class WhyNotEntailedBy(Predicate, name="entailed_by"):
    """entailed_by(Y): the action has the condition V = Y instead, which entails V = X."""

    y: ConstantStr


class WhyNotStartsOther(Predicate, name="starts_other"):
    """starts_other(K,Y): V = Y (maybe unknown) at boundary K, where the action starts."""

    k: int
    y: ConstantStr


class WhyNotEndsOther(Predicate, name="ends_other"):
    """ends_other(K,Y): V = Y (maybe unknown) at boundary K, where the action ends."""

    k: int
    y: ConstantStr


class WhyNotDropped(Predicate, name="dropped"):
    """dropped: a repair stopped checking the action's effect on V."""


class WhyNotUnchanged(Predicate, name="unchanged"):
    """unchanged(K): V = X already holds at boundary K, where the action starts."""

    k: int


class WhyNotLast(Predicate, name="last"):
    """last: the action is the last one; no next action needs V = X."""


class WhyNotNextChanges(Predicate, name="next_changes"):
    """next_changes(B,Y): the next action B changes V, to Y."""

    b: int
    y: ConstantStr


class WhyNotNotLast(Predicate, name="not_last"):
    """not_last(B): V is the task goal's variable but action B follows."""

    b: int


class WhyNotGoalOn(Predicate, name="goal_on"):
    """goal_on(W): the task goal is on variable W, not on V."""

    w: ConstantStr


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


class WhyNot(Predicate, name="why_not"):
    """why_not(A,Role,V,X,Why): the asked condition V = X of action A is absent because Why."""

    a: int
    role: ConstantStr
    v: ConstantStr
    x: ConstantStr
    # one of WHY_NOT_KINDS
    why: Predicate = field(combine_fields([kind.Field for kind in WHY_NOT_KINDS]))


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
    """The typed atoms of one solve of :data:`CONDITION_PROGRAMS`, each tuple sorted (each
    field's annotation names its predicate: :func:`~cobt.asp.solver.typed_record`)."""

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
    the same facts as ASP text (``texts``: a skill's stored ``facts.lp``). Inside
    :func:`answers_kept`, the same facts are solved once."""
    facts = tuple(facts)
    kept = _kept.get()
    if kept is None:
        return typed_record(ConditionAtoms, solve(CONDITION_PROGRAMS, facts, texts=texts))
    key = "\n".join([facts_text(facts)] * bool(facts) + list(texts))
    if key not in kept:
        kept[key] = typed_record(ConditionAtoms, solve(CONDITION_PROGRAMS, facts, texts=texts))
    return kept[key]


_kept: contextvars.ContextVar[dict[str, ConditionAtoms] | None] = contextvars.ContextVar(
    "cobt_condition_answers", default=None
)


@contextlib.contextmanager
def answers_kept() -> Iterator[None]:
    """While inside, :func:`solve_conditions` answers the same facts (typed, or as the text they
    are stored as) from the answer it gave first: learning a skill and storing it (whose
    ``derived.lp`` holds the reasons of its ``facts.lp``) solve the same facts twice. Nothing is
    kept after the block, so a learning is never answered from another's solve."""
    token = _kept.set({})
    try:
        yield
    finally:
        _kept.reset(token)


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
