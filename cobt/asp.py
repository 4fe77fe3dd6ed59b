"""The one place where Python talks to clingo.

The programs under ``logic/`` are read and parsed once and cached. Python values become ASP facts
through clorm's typed predicates (the only ASP text written here is the printout of those facts,
for the knowledge base), every call grounds and solves once, and the shown atoms come back as
typed predicates. The predicates mirror the headers
of the ``.lp`` files: input predicates are what this module writes, output predicates are what
``logic/output.lp`` shows.

Knowledge-base queries (:func:`run_query`) run here too: every skill is described by the
skill-scoped predicates of :data:`QUERY_SCHEMA`, and a user's query (an atom pattern or an ASP
program) is parsed with clingo's AST and grounded over them.

Unknown values (``None`` in a :class:`~cobt.grounding.GroundedState`) are written as the absence
of a ``holds/3`` (or ``inside/4``) fact; the programs read them back as the constant ``unknown``.
"""

from __future__ import annotations

import functools
import math
import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path

import clingo
from clingo import ast
from clorm import (
    BaseField,
    ConstantField,
    IntegerField,
    Predicate,
    StringField,
    combine_fields,
    unify,
)

from cobt.errors import LogicError
from cobt.grounding import VARIABLES, GroundedState

LOGIC_DIR = Path(__file__).resolve().parent.parent / "logic"
"""The project's ``logic/`` directory: the ASP programs, next to the ``cobt`` package."""

CONDITION_PROGRAMS = ("conditions.lp", "conflicts.lp", "explanations.lp", "output.lp")
"""The programs that derive conditions, conflicts and reasons, in load order."""

WHY_NOT_PROGRAMS = ("conditions.lp", "why_not.lp", "output.lp")
"""The programs that say why a condition is absent, in load order."""

REPAIR_PROGRAMS = ("conditions.lp", "conflicts.lp", "repairs.lp", "output.lp")
"""The programs that find the smallest repairs (an optimisation), in load order."""

UNKNOWN = "unknown"
"""The constant the programs use for an unknown value."""


# --- input predicates (written by this module) -----------------------------------------------


class Boundary(Predicate):
    """boundary(K): K = 0..N are the boundaries of the demonstration."""

    k = IntegerField

    class Meta:
        name = "boundary"


class Variable(Predicate):
    """variable(V): a state variable (g, o, e)."""

    v = ConstantField

    class Meta:
        name = "variable"


class Holds(Predicate):
    """holds(K,V,X): V has the known value X at boundary K."""

    k = IntegerField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "holds"


class Time(Predicate):
    """time(K,Ms): boundary K is at Ms milliseconds of the demonstration."""

    k = IntegerField
    ms = IntegerField

    class Meta:
        name = "time"


class Sample(Predicate):
    """sample(A,S): S = 1..M are the interior samples of segment A (boundary A-1 to A)."""

    a = IntegerField
    s = IntegerField

    class Meta:
        name = "sample"


class Inside(Predicate):
    """inside(A,S,V,X): V has the known value X at interior sample S of segment A."""

    a = IntegerField
    s = IntegerField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "inside"


class Drop(Predicate):
    """drop(A,V): the effect condition of action A on V is not checked (input or repair)."""

    a = IntegerField
    v = ConstantField

    class Meta:
        name = "drop"


class Merge(Predicate):
    """merge(K): boundary K is dropped, the actions meeting at K become one (a repair)."""

    k = IntegerField

    class Meta:
        name = "merge"


class Accept(Predicate):
    """accept(A,V): the flip of V inside action A is a retry of A's own change (a repair)."""

    a = IntegerField
    v = ConstantField

    class Meta:
        name = "accept"


class Target(Predicate):
    """target(Name): the object carried in the demonstration."""

    name = StringField

    class Meta:
        name = "target"


class Goal(Predicate):
    """goal(Name): the object the target ends up nearest to."""

    name = StringField

    class Meta:
        name = "goal"


# --- output predicates (shown by logic/output.lp) --------------------------------------------


class Action(Predicate):
    """action(A): A is an action (named by the boundary it ends at)."""

    a = IntegerField

    class Meta:
        name = "action"


class Start(Predicate):
    """start(A,K): action A starts at boundary K."""

    a = IntegerField
    k = IntegerField

    class Meta:
        name = "start"


class Pre(Predicate):
    """pre(A,V,X): precondition V = X of action A."""

    a = IntegerField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "pre"


class Eff(Predicate):
    """eff(A,V,X): effect condition V = X of action A."""

    a = IntegerField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "eff"


class Livelock(Predicate):
    """livelock(A,V,X,Y): the next action changes A's effect V = X to Y, not entailing X."""

    a = IntegerField
    v = ConstantField
    x = ConstantField
    y = ConstantField

    class Meta:
        name = "livelock"


class NoChange(Predicate):
    """no_change(A): action A changes no variable."""

    a = IntegerField

    class Meta:
        name = "no_change"


class GoalNotReached(Predicate):
    """goal_not_reached(A,V,X): the last action A ends with V = X, short of the task goal."""

    a = IntegerField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "goal_not_reached"


class FlipInside(Predicate):
    """flip_inside(A,V,X,Y): inside action A, V goes from X to Y and back to X."""

    a = IntegerField
    v = ConstantField
    x = ConstantField
    y = ConstantField

    class Meta:
        name = "flip_inside"


class WhyHoldsBefore(Predicate):
    """holds_before(K): the value holds at boundary K, where the action starts."""

    k = IntegerField

    class Meta:
        name = "holds_before"


class WhyChanged(Predicate):
    """changed(F,K0,K1): the variable changed from F to the value between boundaries K0 and K1."""

    previous = ConstantField
    k0 = IntegerField
    k1 = IntegerField

    class Meta:
        name = "changed"


class WhyNeededBy(Predicate):
    """needed_by(B): the next action B needs the value and does not change it."""

    b = IntegerField

    class Meta:
        name = "needed_by"


class WhyTaskGoal(Predicate):
    """task_goal: the value is the target's final relation, the task goal."""

    class Meta:
        name = "task_goal"


class Reason(Predicate):
    """reason(A,Role,V,X,Why): condition V = X (Role pre or eff) of action A is there because Why."""

    a = IntegerField
    role = ConstantField
    v = ConstantField
    x = ConstantField
    why = combine_fields(
        [WhyHoldsBefore.Field, WhyChanged.Field, WhyNeededBy.Field, WhyTaskGoal.Field]
    )

    class Meta:
        name = "reason"


class Ask(Predicate):
    """ask(A,Role,V,X): the condition V = X (Role pre or eff) of action A, asked why not."""

    a = IntegerField
    role = ConstantField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "ask"


class WhyNotPresent(Predicate):
    """present: the asked condition is there after all."""

    class Meta:
        name = "present"


class WhyNotNoAction(Predicate):
    """no_action(N): the asked action is not one of the actions 1..N."""

    n = IntegerField

    class Meta:
        name = "no_action"


class WhyNotEntailedBy(Predicate):
    """entailed_by(Y): the action has the condition V = Y instead, which entails V = X."""

    y = ConstantField

    class Meta:
        name = "entailed_by"


class WhyNotStartsOther(Predicate):
    """starts_other(K,Y): V = Y (maybe unknown) at boundary K, where the action starts."""

    k = IntegerField
    y = ConstantField

    class Meta:
        name = "starts_other"


class WhyNotEndsOther(Predicate):
    """ends_other(K,Y): V = Y (maybe unknown) at boundary K, where the action ends."""

    k = IntegerField
    y = ConstantField

    class Meta:
        name = "ends_other"


class WhyNotDropped(Predicate):
    """dropped: a repair stopped checking the action's effect on V."""

    class Meta:
        name = "dropped"


class WhyNotUnchanged(Predicate):
    """unchanged(K): V = X already holds at boundary K, where the action starts."""

    k = IntegerField

    class Meta:
        name = "unchanged"


class WhyNotLast(Predicate):
    """last: the action is the last one; no next action needs V = X."""

    class Meta:
        name = "last"


class WhyNotNextChanges(Predicate):
    """next_changes(B,Y): the next action B changes V, to Y."""

    b = IntegerField
    y = ConstantField

    class Meta:
        name = "next_changes"


class WhyNotNotLast(Predicate):
    """not_last(B): V is the task goal's variable but action B follows."""

    b = IntegerField

    class Meta:
        name = "not_last"


class WhyNotGoalOn(Predicate):
    """goal_on(W): the task goal is on variable W, not on V."""

    w = ConstantField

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

    a = IntegerField
    role = ConstantField
    v = ConstantField
    x = ConstantField
    why = combine_fields([kind.Field for kind in WHY_NOT_KINDS])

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


# --- programs and solving --------------------------------------------------------------------


@functools.cache
def program(name: str) -> str:
    """The text of ``logic/<name>``, read once.

    Raises:
        LogicError: the ``logic/`` directory or the program is missing.
    """
    if not LOGIC_DIR.is_dir():
        raise LogicError(
            f"the ASP programs directory {LOGIC_DIR} is missing "
            "(expected logic/ next to the cobt package)"
        )
    path = LOGIC_DIR / name
    if not path.is_file():
        available = ", ".join(sorted(p.name for p in LOGIC_DIR.glob("*.lp"))) or "none"
        raise LogicError(f"ASP program {path} is missing (available: {available})")
    return path.read_text(encoding="utf-8")


@functools.cache
def _parsed(name: str) -> tuple[ast.AST, ...]:
    """The statements of ``logic/<name>``, parsed once (parsing costs more than grounding)."""
    statements: list[ast.AST] = []
    try:
        ast.parse_string(program(name), statements.append)
    except RuntimeError as error:
        raise LogicError(f"ASP program {LOGIC_DIR / name} does not parse: {error}") from error
    return tuple(statements)


def _grounded(
    programs: Sequence[str],
    facts: Iterable[Predicate | clingo.Symbol],
    texts: Sequence[str],
    arguments: Sequence[str] = (),
) -> clingo.Control:
    messages: list[str] = []

    def log(_code: clingo.MessageCode, message: str) -> None:
        messages.append(message.strip())

    control = clingo.Control(["--warn=none", *arguments], logger=log)
    try:
        with ast.ProgramBuilder(control) as builder:
            for name in programs:
                for statement in _parsed(name):
                    builder.add(statement)
        for text in texts:
            control.add("base", [], text)
        with control.backend() as backend:
            for fact in facts:
                symbol = fact.raw if isinstance(fact, Predicate) else fact
                backend.add_rule([backend.add_atom(symbol)])
        control.ground([("base", [])])
    except RuntimeError as error:
        detail = "; ".join(messages) or str(error)
        raise LogicError(f"clingo could not ground {', '.join(programs)}: {detail}") from error
    return control


def solve(
    programs: Sequence[str],
    facts: Iterable[Predicate | clingo.Symbol] = (),
    *,
    texts: Sequence[str] = (),
) -> tuple[clingo.Symbol, ...]:
    """Ground and solve once; return the shown atoms of the last model found.

    Args:
        programs: names of programs under ``logic/``, loaded in this order.
        facts: typed facts (clorm predicates or clingo symbols) added before grounding.
        texts: further ASP text taken as it is (a stored fact file, a user's query).

    For a stratified program the last model is the only one; for an optimisation it is an
    optimal one.

    Raises:
        LogicError: a program is missing or malformed, or there is no model.
    """
    control = _grounded(programs, facts, texts)
    last: list[clingo.Symbol] | None = None

    def on_model(model: clingo.Model) -> None:
        nonlocal last
        last = model.symbols(shown=True)

    result = control.solve(on_model=on_model)
    if not result.satisfiable or last is None:
        raise LogicError(f"the programs {', '.join(programs)} have no model for these facts")
    return tuple(last)


def solve_optimal(
    programs: Sequence[str],
    facts: Iterable[Predicate | clingo.Symbol] = (),
    *,
    texts: Sequence[str] = (),
) -> tuple[tuple[clingo.Symbol, ...], ...]:
    """Every optimal model (its shown atoms) of an optimisation; empty when there is no model.

    Raises:
        LogicError: a program is missing or malformed.
    """
    control = _grounded(programs, facts, texts, ("--opt-mode=optN", "--models=0"))
    optimal: list[tuple[clingo.Symbol, ...]] = []

    def on_model(model: clingo.Model) -> None:
        if model.optimality_proven:
            optimal.append(tuple(model.symbols(shown=True)))

    control.solve(on_model=on_model)
    return tuple(optimal)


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
            facts.append(Time(k=k, ms=_milliseconds(times[k])))
        facts.extend(Holds(k=k, v=v, x=x) for v in VARIABLES if (x := state.value(v)) is not None)
    return tuple(facts)


def facts_text(facts: Iterable[Predicate]) -> str:
    """The facts as ASP text: a line per boundary (with its time), a line per segment interior."""
    lines: list[list[str]] = [[]]
    for fact in facts:
        starts_line = isinstance(fact, Boundary) or (isinstance(fact, Sample) and fact.s == 1)
        if starts_line:
            lines.append([])
        lines[-1].append(f"{fact.raw}.")
    return "\n".join(" ".join(line) for line in lines if line) + "\n"


def solve_conditions(facts: Iterable[Predicate] = (), texts: Sequence[str] = ()) -> ConditionAtoms:
    """Derive conditions, conflicts and reasons from :func:`condition_facts` output, or from
    the same facts as ASP text (``texts``: a skill's stored ``facts.lp``)."""
    symbols = solve(CONDITION_PROGRAMS, facts, texts=texts)
    by_type: dict[type, list[Predicate]] = {kind: [] for kind in CONDITION_OUTPUT}
    for fact in unify(CONDITION_OUTPUT, symbols):
        by_type[type(fact)].append(fact)

    def sorted_(kind: type) -> tuple:
        return tuple(sorted(by_type[kind]))

    return ConditionAtoms(
        starts=sorted_(Start),
        pre=sorted_(Pre),
        eff=sorted_(Eff),
        livelock=sorted_(Livelock),
        no_change=sorted_(NoChange),
        goal_not_reached=sorted_(GoalNotReached),
        flip_inside=sorted_(FlipInside),
        reasons=sorted_(Reason),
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
    return tuple(sorted(unify([WhyNot], symbols)))


def _milliseconds(seconds: float) -> int:
    if not math.isfinite(seconds):
        raise LogicError(f"boundary time {seconds!r} s is not finite")
    return round(seconds * 1000)


# --- the knowledge base as facts, and queries over it ----------------------------------------


class QueryError(LogicError):
    """A knowledge-base query is malformed or has no answer set: quotes clingo's message."""


_IDENTIFIER = re.compile(r"^_*[a-z][A-Za-z0-9_']*$")


class NameField(BaseField):
    """A skill or object name: an ASP constant when it is a lowercase identifier (``cube``),
    else a string (``"Cube-2"``), so that queries can write names as they are."""

    pytocl = lambda name: (  # noqa: E731 (clorm reads the conversions as class attributes)
        clingo.Function(name) if _IDENTIFIER.match(name) and name != "not" else clingo.String(name)
    )
    cltopy = lambda symbol: (  # noqa: E731
        symbol.name if symbol.type == clingo.SymbolType.Function else symbol.string
    )


class KbSkill(Predicate):
    """skill(S): S is a skill in the knowledge base."""

    s = NameField

    class Meta:
        name = "skill"


class KbTarget(Predicate):
    """target(S,O): skill S carries object O."""

    s = NameField
    o = NameField

    class Meta:
        name = "target"


class KbGoal(Predicate):
    """goal(S,O): skill S puts its target on (or in) object O."""

    s = NameField
    o = NameField

    class Meta:
        name = "goal"


class KbObject(Predicate):
    """object(S,O): object O was in skill S's demonstration."""

    s = NameField
    o = NameField

    class Meta:
        name = "object"


class KbAction(Predicate):
    """action(S,A): A = 1..N are the actions of skill S."""

    s = NameField
    a = IntegerField

    class Meta:
        name = "action"


class KbLabel(Predicate):
    """label(S,A,L): action A of skill S is a reach, grasp, transport, place, release, retreat
    or move."""

    s = NameField
    a = IntegerField
    label = ConstantField

    class Meta:
        name = "label"


class KbStart(Predicate):
    """start(S,A,K): action A of skill S runs from boundary K to boundary A."""

    s = NameField
    a = IntegerField
    k = IntegerField

    class Meta:
        name = "start"


class KbPre(Predicate):
    """pre(S,A,V,X): precondition V = X of action A of skill S."""

    s = NameField
    a = IntegerField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "pre"


class KbEff(Predicate):
    """eff(S,A,V,X): effect condition V = X of action A of skill S."""

    s = NameField
    a = IntegerField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "eff"


class KbRelativeObject(Predicate):
    """relative_object(S,A,O): the motion of action A of skill S is relative to object O."""

    s = NameField
    a = IntegerField
    o = NameField

    class Meta:
        name = "relative_object"


class KbBoundary(Predicate):
    """boundary(S,K): K = 0..N are the boundaries of skill S."""

    s = NameField
    k = IntegerField

    class Meta:
        name = "boundary"


class KbTime(Predicate):
    """time(S,K,Ms): boundary K of skill S is at Ms milliseconds of its demonstration."""

    s = NameField
    k = IntegerField
    ms = IntegerField

    class Meta:
        name = "time"


class KbState(Predicate):
    """state(S,K,V,X): V = X at boundary K of skill S; X = unknown when it is not known."""

    s = NameField
    k = IntegerField
    v = ConstantField
    x = ConstantField

    class Meta:
        name = "state"


class KbDistance(Predicate):
    """distance(S,K,What,Mm): at boundary K of skill S, What (ee_target: end effector to
    target; target_goal: target to its goal position) measured Mm millimetres (rounded)."""

    s = NameField
    k = IntegerField
    what = ConstantField
    mm = IntegerField

    class Meta:
        name = "distance"


class KbReason(Predicate):
    """reason(S,A,Role,V,X,Why): condition V = X of action A of skill S is there because Why
    (the Why terms of logic/explanations.lp)."""

    s = NameField
    a = IntegerField
    role = ConstantField
    v = ConstantField
    x = ConstantField
    why = combine_fields(
        [WhyHoldsBefore.Field, WhyChanged.Field, WhyNeededBy.Field, WhyTaskGoal.Field]
    )

    class Meta:
        name = "reason"


class KbConflict(Predicate):
    """conflict(S,A,Kind): action A of skill S takes part in a conflict of Kind (livelock,
    no_change, goal_not_reached, flip_inside)."""

    s = NameField
    a = IntegerField
    kind = ConstantField

    class Meta:
        name = "conflict"


class KbRepaired(Predicate):
    """repaired(S): skill S was repaired when it was learned."""

    s = NameField

    class Meta:
        name = "repaired"


class KbDropped(Predicate):
    """dropped(S,A,V): a repair stopped checking the effect of action A of skill S on V."""

    s = NameField
    a = IntegerField
    v = ConstantField

    class Meta:
        name = "dropped"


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
    lines: list[list[str]] = [[DERIVED_HEADER], []]
    for fact in facts:
        if isinstance(fact, (KbAction, KbBoundary)):
            lines.append([])
        lines[-1].append(f"{fact.raw}.")
    return "\n".join(" ".join(line) for line in lines if line) + "\n"


@dataclass(frozen=True)
class QueryTable:
    """The answers of one shown predicate (``predicate`` "name/arity", or None for the
    variables of an atom pattern): ``columns`` names, ``rows`` sorted, each value an int or a
    str (constants and strings as their text, other terms as ASP text)."""

    predicate: str | None
    columns: tuple[str, ...]
    rows: tuple[tuple[int | str, ...], ...]


@dataclass(frozen=True)
class QueryAnswers:
    """All answers of a query: a table per shown predicate, and clingo's warnings (atoms the
    query uses that no skill fact or rule defines)."""

    tables: tuple[QueryTable, ...]
    warnings: tuple[str, ...]


# --- what a query may say: directives checked before clingo reads the text -------------------
#
# clingo's parser resolves `#include` while it parses (it opens the file), so the text of a
# query is scanned here first, the way clingo's lexer reads it: strings ("..." with the escapes
# \" \\ \n, on one line) and comments (% to the end of the line, %* ... *% nested) are skipped,
# and every other `#name` must be one of QUERY_DIRECTIVES. What the scanner cannot read exactly
# as clingo does (a malformed string, an open block comment, a NUL character) is refused too.

QUERY_DIRECTIVES = frozenset(
    {
        # statements: what to show, predicates defined elsewhere, constants, the base part
        "show", "defined", "const", "program",
        # aggregates and special terms inside rules
        "count", "sum", "min", "max", "inf", "infimum", "sup", "supremum", "true", "false",
    }
)  # fmt: skip
"""The ``#`` directives a query may use (``#program`` only as ``#program base.``); nothing
else, so a query can neither read files (``#include``), run code (``#script``, ``#lua``,
``#python``), nor change how the knowledge base is solved."""

_NO_FILES = "a query may not read files"
_NO_SCRIPTS = "a query may not run scripts"
_NO_OPTIMISATION = "a query is answered from its first answer set, not optimised"
_NO_SOLVER_DIRECTIVES = "a query may not direct the solver"
_REFUSED_DIRECTIVES = {
    "include": _NO_FILES,
    "script": _NO_SCRIPTS,
    "lua": _NO_SCRIPTS,
    "python": _NO_SCRIPTS,
    "end": _NO_SCRIPTS,
    "minimize": _NO_OPTIMISATION,
    "minimise": _NO_OPTIMISATION,
    "maximize": _NO_OPTIMISATION,
    "maximise": _NO_OPTIMISATION,
    "external": _NO_SOLVER_DIRECTIVES,
    "heuristic": _NO_SOLVER_DIRECTIVES,
    "project": _NO_SOLVER_DIRECTIVES,
    "edge": _NO_SOLVER_DIRECTIVES,
    "theory": _NO_SOLVER_DIRECTIVES,
}
"""Why a directive is refused; any other name is not a directive a query may use."""

_VALID_DIRECTIVES = (
    "the directives a query may use: #show, #defined, #const, #program base, and the "
    "aggregates and terms #count, #sum, #min, #max, #inf, #sup, #true, #false"
)
_DIRECTIVE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_']*")
_STRING_ESCAPES = frozenset('"\\n')


def refuse_directives(query: str) -> None:
    """Refuse a query that uses a directive other than :data:`QUERY_DIRECTIVES` (outside its
    strings and comments), or that clingo's lexer might read otherwise than this scanner.

    Reads the text only; clingo never sees a refused query.

    Raises:
        QueryError: naming the directive (or the malformed string or comment) and its position
            ``query:LINE:COLUMN`` (1-based, columns in characters).
    """
    n = len(query)
    i = 0
    while i < n:
        c = query[i]
        if c == "\0":
            raise QueryError(
                f"the query has a NUL character at {_position(query, i)}; a query is text"
            )
        if c == '"':
            i = _string_end(query, i)
        elif query.startswith("%*", i):
            i = _block_comment_end(query, i)
        elif c == "%":
            end = query.find("\n", i)
            i = n if end < 0 else end + 1
        elif c == "#":
            match = _DIRECTIVE_NAME.match(query, i + 1)
            name = match.group() if match else ""
            if name and name not in QUERY_DIRECTIVES:
                why = _REFUSED_DIRECTIVES.get(name, "it is not a directive a query may use")
                raise QueryError(
                    f"the query uses #{name} at {_position(query, i)}: {why}; {_VALID_DIRECTIVES}"
                )
            i = match.end() if match else i + 1
        else:
            i += 1


def _string_end(text: str, start: int) -> int:
    """The index after the string that opens at ``start`` (clingo's strings: one line, the
    escapes \\" \\\\ \\n)."""
    i = start + 1
    while i < len(text):
        c = text[i]
        if c == '"':
            return i + 1
        if c == "\n":
            break
        if c == "\\":
            if i + 1 >= len(text) or text[i + 1] not in _STRING_ESCAPES:
                escape = text[i : i + 2].replace("\n", "\\n")
                raise QueryError(
                    f"the query's string at {_position(text, start)} has the escape {escape!r} "
                    f'at {_position(text, i)}; a string may only escape \\" \\\\ and \\n'
                )
            i += 2
        else:
            i += 1
    raise QueryError(
        f"the query's string at {_position(text, start)} is not closed on its line; close it "
        'with " (write \\" for a quote, \\n for a line break)'
    )


def _block_comment_end(text: str, start: int) -> int:
    """The index after the block comment that opens at ``start`` (``%* ... *%``, nested as
    clingo nests them)."""
    depth, i = 1, start + 2
    while i < len(text):
        if text.startswith("%*", i):
            depth, i = depth + 1, i + 2
        elif text.startswith("*%", i):
            depth, i = depth - 1, i + 2
            if depth == 0:
                return i
        else:
            i += 1
    raise QueryError(
        f"the query's block comment at {_position(text, start)} is not closed; close it with *%"
    )


def _position(text: str, i: int) -> str:
    """``query:LINE:COLUMN`` of index ``i`` of ``text``, both 1-based."""
    line = text.count("\n", 0, i) + 1
    column = i - (text.rfind("\n", 0, i) + 1) + 1
    return f"query:{line}:{column}"


_QUERY_STATEMENTS = frozenset(
    {
        ast.ASTType.Rule,
        ast.ASTType.ShowSignature,
        ast.ASTType.ShowTerm,
        ast.ASTType.Defined,
        ast.ASTType.Definition,
        ast.ASTType.Comment,
        ast.ASTType.Program,
    }
)


def _refuse_statements(statements: Sequence[ast.AST]) -> None:
    """The second line behind :func:`refuse_directives`: every parsed statement is a rule,
    ``#show``, ``#defined``, ``#const``, a comment or ``#program base.``."""
    for s in statements:
        kind = s.ast_type
        if kind == ast.ASTType.Program and (s.name != "base" or s.parameters):
            why = "only #program base. (the part that is grounded)"
        elif kind == ast.ASTType.Minimize:
            why = _NO_OPTIMISATION
        elif kind not in _QUERY_STATEMENTS:
            why = "a query may only have rules, #show, #defined, #const and #program base."
        else:
            continue
        begin = s.location.begin
        raise QueryError(
            f"the query has a {kind.name} statement at query:{begin.line}:{begin.column} "
            f"({str(s)[:80]!r}): {why}"
        )


def run_query(query: str, texts: Sequence[str], *, max_rows: int | None = None) -> QueryAnswers:
    """Answer ``query`` over facts given as ASP text (every skill's derived facts).

    ``query`` is either an atom pattern or a conjunction of literals (``eff(S,A,g,close),
    relative_object(S,A,tray)``): one table of the bindings of its variables; or an ASP program
    (it contains ``:-`` or a ``#`` directive): a table per shown predicate, its head predicates
    when it has no ``#show``. Its directives are checked (:func:`refuse_directives`) before
    clingo reads it. ``max_rows`` caps the answers (rows of all tables together).

    Runs in the calling process without time or memory limits: a query from a user runs in
    :mod:`cobt.sandbox`.

    Raises:
        QueryError: the query uses a directive a query may not use, does not parse, uses a
            predicate the knowledge base does not have (pattern), is unsafe, has no answer set,
            or has more than ``max_rows`` answers.
    """
    refuse_directives(query)
    messages: list[str] = []
    warnings: list[str] = []

    def log(code: clingo.MessageCode, message: str) -> None:
        if code == clingo.MessageCode.AtomUndefined:
            warnings.append(_query_location(message.strip()))
        else:
            messages.append(message.strip())

    is_program = ":-" in query or "#" in query
    statements: list[ast.AST] = []
    try:
        if is_program:
            ast.parse_string(query, statements.append, logger=log)
        else:
            ast.parse_string(":- " + query.strip().rstrip(".") + ".", statements.append, logger=log)
    except RuntimeError as error:
        detail = "; ".join(messages) or str(error)
        offset = 0 if is_program else len(":- ")
        raise QueryError(
            f"the query {query!r} does not parse: {_query_location(detail, offset)}"
        ) from error
    _refuse_statements(statements)
    statements = [
        s for s in statements if s.ast_type not in (ast.ASTType.Program, ast.ASTType.Comment)
    ]
    if is_program:
        program, columns = _program_query(statements)
    else:
        program, columns = _pattern_query(query, statements)
    # A queryable predicate no skill has facts of (repaired/1 in a KB without repairs) is no
    # reason for a warning.
    program += [ast.Defined(_LOCATION, p.meta.name, p.meta.arity, True) for p in QUERY_SCHEMA]

    control = clingo.Control(["--models=2"], logger=log)
    try:
        for text in texts:
            control.add("base", [], text)
        with ast.ProgramBuilder(control) as builder:
            for statement in program:
                builder.add(statement)
        control.ground([("base", [])])
    except RuntimeError as error:
        detail = "; ".join(messages) or str(error)
        raise QueryError(
            f"the query {query!r} cannot be grounded: {_query_location(detail)}"
        ) from error
    models: list[list[clingo.Symbol]] = []

    def on_model(model: clingo.Model) -> bool:
        models.append(model.symbols(shown=True))
        return max_rows is None or len(models[-1]) <= max_rows

    control.solve(on_model=on_model)
    if not models:
        raise QueryError(
            f"the query {query!r} has no answer set: its constraints rule out every model"
        )
    if max_rows is not None and len(models[0]) > max_rows:
        raise QueryError(
            f"the query {query!r} has {len(models[0])} answers, more than the limit of "
            f"{max_rows}; narrow it (bind more arguments, add literals, #show fewer predicates)"
        )
    if len(models) > 1:
        warnings.append("the query has several answer sets (a choice rule?); these are the first's")
    return QueryAnswers(_tables(models[0], columns, is_program), tuple(dict.fromkeys(warnings)))


_LOCATION = ast.Location(ast.Position("<query>", 1, 1), ast.Position("<query>", 1, 1))


def _pattern_query(
    query: str, statements: list[ast.AST]
) -> tuple[list[ast.AST], dict[tuple[str, int], tuple[str, ...]]]:
    """``#show (V1,..,Vn) : <pattern>.`` and ``#show.``: the bindings of the pattern's variables."""
    if len(statements) != 1:
        raise QueryError(
            f"the query {query!r} is not one pattern; join literals with ',' or write a "
            "program with rules (':-')"
        )
    (constraint,) = statements
    known = {(p.meta.name, p.meta.arity) for p in QUERY_SCHEMA}
    for name, arity in _atoms(constraint.body):
        if (name, arity) not in known:
            schema = ", ".join(f"{p.meta.name}/{p.meta.arity}" for p in QUERY_SCHEMA)
            raise QueryError(
                f"the query {query!r} uses {name}/{arity}, which no skill fact has; the "
                f"queryable predicates, each with the skill as first argument: {schema}"
            )
    variables = tuple(
        dict.fromkeys(v for v in _variables(constraint.body) if not v.startswith("_"))
    )
    term = ast.Function(_LOCATION, "", [ast.Variable(_LOCATION, v) for v in variables], 0)
    show = ast.ShowTerm(_LOCATION, term, constraint.body)
    hide = ast.ShowSignature(_LOCATION, "", 0, True)
    return [hide, show], {("", len(variables)): variables}


def _program_query(
    statements: list[ast.AST],
) -> tuple[list[ast.AST], dict[tuple[str, int], tuple[str, ...]]]:
    """The program as given, showing its head predicates when it shows nothing itself (and
    only its show terms when it has no ``#show p/n``); a column is named by the variable the
    rule heads of its predicate agree on at that position."""
    heads: dict[tuple[str, int], list[tuple[str, ...]]] = {}
    signatures = terms = False
    for s in statements:
        signatures |= s.ast_type == ast.ASTType.ShowSignature
        terms |= s.ast_type == ast.ASTType.ShowTerm
        if s.ast_type == ast.ASTType.Rule and s.head.ast_type == ast.ASTType.Literal:
            atom = s.head.atom
            if (
                atom.ast_type == ast.ASTType.SymbolicAtom
                and atom.symbol.ast_type == ast.ASTType.Function
            ):
                f = atom.symbol
                names = tuple(
                    a.name if a.ast_type == ast.ASTType.Variable else "" for a in f.arguments
                )
                heads.setdefault((f.name, len(f.arguments)), []).append(names)
    names = {
        signature: tuple(_column(variants, i) for i in range(signature[1]))
        for signature, variants in heads.items()
    }
    program = list(statements)
    if signatures:
        shown = [
            (s.name, s.arity)
            for s in statements
            if s.ast_type == ast.ASTType.ShowSignature and s.name and s.positive
        ]
    else:
        # Without `#show p/n` clingo shows every atom, the whole knowledge base included.
        program.append(ast.ShowSignature(_LOCATION, "", 0, True))
        shown = [] if terms else list(heads)
        program += [ast.ShowSignature(_LOCATION, n, a, True) for n, a in shown]
    columns = {
        signature: names.get(signature, tuple(f"arg{i}" for i in range(1, signature[1] + 1)))
        for signature in shown
    }
    return program, columns


def _column(heads: list[tuple[str, ...]], i: int) -> str:
    """The variable all ``heads`` have at position ``i`` ('' = not a variable), else argI."""
    names = {head[i] for head in heads}
    name = names.pop() if len(names) == 1 else ""
    return name if name and not name.startswith("_") else f"arg{i + 1}"


def _children(node: ast.AST) -> Iterable[ast.AST]:
    for key in node.child_keys:
        child = getattr(node, key)
        if isinstance(child, ast.AST):
            yield child
        elif isinstance(child, Sequence) and not isinstance(child, str):
            yield from (c for c in child if isinstance(c, ast.AST))


def _walk(nodes: Iterable[ast.AST]) -> Iterable[ast.AST]:
    for node in nodes:
        yield node
        yield from _walk(_children(node))


def _variables(body: Iterable[ast.AST]) -> Iterable[str]:
    return (n.name for n in _walk(body) if n.ast_type == ast.ASTType.Variable)


def _atoms(body: Iterable[ast.AST]) -> Iterable[tuple[str, int]]:
    for n in _walk(body):
        if n.ast_type == ast.ASTType.SymbolicAtom and n.symbol.ast_type == ast.ASTType.Function:
            yield n.symbol.name, len(n.symbol.arguments)


def _query_location(message: str, offset: int = 0) -> str:
    """clingo's message about the query, its columns counted in the user's text."""

    def shift(m: re.Match) -> str:
        cols = "-".join(str(max(1, int(c) - offset)) for c in m[2].split("-"))
        return f"{m[1]}{cols}:"

    message = re.sub(r"(<string>:1:)([\d-]+):", shift, message)
    return message.replace("<string>:", "query:")


def _tables(
    symbols: Sequence[clingo.Symbol],
    columns: dict[tuple[str, int], tuple[str, ...]],
    is_program: bool,
) -> tuple[QueryTable, ...]:
    """A table per signature of ``columns`` (named by its values; empty when nothing matched)
    and per further shown signature, rows sorted."""
    groups: dict[tuple[str, int], set[tuple[int | str, ...]]] = {s: set() for s in columns}
    for symbol in symbols:
        if symbol.type != clingo.SymbolType.Function:
            groups.setdefault(("", 1), set()).add((_python(symbol),))
            continue
        groups.setdefault((symbol.name, len(symbol.arguments)), set()).add(
            tuple(_python(a) for a in symbol.arguments)
        )
    tables = []
    for (name, arity), rows in groups.items():
        names = columns.get((name, arity)) or tuple(f"arg{i}" for i in range(1, arity + 1))
        predicate = (f"{name}/{arity}" if name else "term") if is_program else None
        ordered = tuple(sorted(rows, key=lambda row: tuple((isinstance(v, str), v) for v in row)))
        tables.append(QueryTable(predicate, names, ordered))
    return tuple(tables)


def _python(symbol: clingo.Symbol) -> int | str:
    if symbol.type == clingo.SymbolType.Number:
        return symbol.number
    if symbol.type == clingo.SymbolType.String:
        return symbol.string
    if symbol.type == clingo.SymbolType.Function and not symbol.arguments and symbol.name:
        return symbol.name
    return str(symbol)


# --- composition: goal scenes against the knowledge base --------------------------------------
#
# The skills are described with the knowledge-base vocabulary above (skill/1, target/2, goal/2,
# object/2, relative_object/3: KbSkill, KbTarget, KbGoal, KbObject, KbRelativeObject).

COMPOSITION_PROGRAMS = ("composition.lp",)
"""The program that matches a goal scene to skills, picks references and orders them."""


class SceneObject(Predicate):
    """scene_object(O,I): O is in the goal scene, the I-th object listed (1-based)."""

    o = NameField
    i = IntegerField

    class Meta:
        name = "scene_object"


class SceneRole(Predicate):
    """role(O,R): the goal scene marks O with R = place or reference."""

    o = NameField
    role = ConstantField

    class Meta:
        name = "role"


class SceneDistance(Predicate):
    """scene_distance(O1,O2,Mm): the scene positions of O1 and O2 are Mm millimetres apart."""

    o1 = NameField
    o2 = NameField
    mm = IntegerField

    class Meta:
        name = "scene_distance"


class CollisionDistance(Predicate):
    """collision_distance(Mm): two placed objects closer than Mm millimetres collide."""

    mm = IntegerField

    class Meta:
        name = "collision_distance"


class Match(Predicate):
    """match(S,O): skill S places scene object O, its target."""

    s = NameField
    o = NameField

    class Meta:
        name = "match"


class Alternative(Predicate):
    """alternative(S,O): S carries O too, but another skill was preferred."""

    s = NameField
    o = NameField

    class Meta:
        name = "alternative"


class WhyMemorisedGoal(Predicate):
    """memorised_goal: the reference is the skill's memorised goal object, in the scene."""

    class Meta:
        name = "memorised_goal"


class WhyNearest(Predicate):
    """nearest(Mm): the reference is the nearest scene object the skill's demonstration did not
    involve, Mm mm from the target."""

    mm = IntegerField

    class Meta:
        name = "nearest"


class Reference(Predicate):
    """reference(S,R,Why): skill S's new goal is expressed in the frame of R because Why."""

    s = NameField
    r = NameField
    why = combine_fields([WhyMemorisedGoal.Field, WhyNearest.Field])

    class Meta:
        name = "reference"


class WhyGoalIsReference(Predicate):
    """goal_is_reference(R): the earlier skill's memorised goal R is the later one's borrowed
    reference (the paper's rule)."""

    r = NameField

    class Meta:
        name = "goal_is_reference"


class WhyReferenceIsTarget(Predicate):
    """reference_is_target(R): the later skill's reference R is the earlier skill's target."""

    r = NameField

    class Meta:
        name = "reference_is_target"


class Before(Predicate):
    """before(A,B,Why): skill A must run before skill B because Why."""

    a = NameField
    b = NameField
    why = combine_fields([WhyGoalIsReference.Field, WhyReferenceIsTarget.Field])

    class Meta:
        name = "before"


class Depth(Predicate):
    """depth(S,D): the longest chain of skills that must run before S has D skills."""

    s = NameField
    d = IntegerField

    class Meta:
        name = "depth"


class Position(Predicate):
    """position(S,P): skill S runs P-th (1-based)."""

    s = NameField
    p = IntegerField

    class Meta:
        name = "position"


class UnknownObject(Predicate):
    """unknown_object(O): O is in no skill's demonstration and not marked reference."""

    o = NameField

    class Meta:
        name = "unknown_object"


class NoSkill(Predicate):
    """no_skill(O): O is marked role=place but no skill carries it."""

    o = NameField

    class Meta:
        name = "no_skill"


class Collision(Predicate):
    """collision(O1,O2,Mm): placed objects O1 and O2 are only Mm millimetres apart."""

    o1 = NameField
    o2 = NameField
    mm = IntegerField

    class Meta:
        name = "collision"


class Circular(Predicate):
    """circular(A,B): skills A and B must each run before the other."""

    a = NameField
    b = NameField

    class Meta:
        name = "circular"


class NoReference(Predicate):
    """no_reference(S): no other scene object to express skill S's new goal in."""

    s = NameField

    class Meta:
        name = "no_reference"


class MissingObject(Predicate):
    """missing_object(S,A,O): action A of skill S moves relative to O, which the scene lacks."""

    s = NameField
    a = IntegerField
    o = NameField

    class Meta:
        name = "missing_object"


class NothingPlaced(Predicate):
    """nothing_placed: no scene object is the target of a skill."""

    class Meta:
        name = "nothing_placed"


COMPOSITION_OUTPUT = (
    Match,
    Alternative,
    Reference,
    Before,
    Depth,
    Position,
    UnknownObject,
    NoSkill,
    Collision,
    Circular,
    NoReference,
    MissingObject,
    NothingPlaced,
)


@dataclass(frozen=True)
class CompositionAtoms:
    """The typed atoms of one solve of :data:`COMPOSITION_PROGRAMS`, each tuple sorted
    (``positions`` by position)."""

    matches: tuple[Match, ...]
    alternatives: tuple[Alternative, ...]
    references: tuple[Reference, ...]
    before: tuple[Before, ...]
    depths: tuple[Depth, ...]
    positions: tuple[Position, ...]
    unknown_objects: tuple[UnknownObject, ...]
    no_skill: tuple[NoSkill, ...]
    collisions: tuple[Collision, ...]
    circular: tuple[Circular, ...]
    no_reference: tuple[NoReference, ...]
    missing_objects: tuple[MissingObject, ...]
    nothing_placed: bool


COMPOSITION_HEADER = "% cobt composition facts, schema 1"
"""The first line of a composite's stored facts."""


def composition_text(facts: Iterable[Predicate]) -> str:
    """Composition input facts as ASP text: the header line, then a line per skill and per
    scene object."""
    lines: list[list[str]] = [[COMPOSITION_HEADER], []]
    for fact in facts:
        if isinstance(fact, (KbSkill, SceneObject)):
            lines.append([])
        lines[-1].append(f"{fact.raw}.")
    return "\n".join(" ".join(line) for line in lines if line) + "\n"


def solve_composition(
    facts: Iterable[Predicate] = (), texts: Sequence[str] = ()
) -> CompositionAtoms:
    """Match, reference, order and conflicts of a goal scene against skills: from typed facts
    (skills in the knowledge-base vocabulary, the scene's SceneObject, SceneRole, SceneDistance
    and CollisionDistance) or from the same facts as ASP text (a composite's stored facts)."""
    symbols = solve(COMPOSITION_PROGRAMS, facts, texts=texts)
    by_type: dict[type, list[Predicate]] = {kind: [] for kind in COMPOSITION_OUTPUT}
    for fact in unify(COMPOSITION_OUTPUT, symbols):
        by_type[type(fact)].append(fact)

    def sorted_(kind: type) -> tuple:
        return tuple(sorted(by_type[kind]))

    return CompositionAtoms(
        matches=sorted_(Match),
        alternatives=sorted_(Alternative),
        references=sorted_(Reference),
        before=sorted_(Before),
        depths=sorted_(Depth),
        positions=tuple(sorted(by_type[Position], key=lambda p: p.p)),
        unknown_objects=sorted_(UnknownObject),
        no_skill=sorted_(NoSkill),
        collisions=sorted_(Collision),
        circular=sorted_(Circular),
        no_reference=sorted_(NoReference),
        missing_objects=sorted_(MissingObject),
        nothing_placed=bool(by_type[NothingPlaced]),
    )
