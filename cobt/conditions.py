"""Conditions (design §5): the pre and effect conditions of every action, their conflicts, the
reasons each condition is there, and the smallest repairs of a conflicted demonstration.

The rule lives in ``logic/*.lp``; this module validates the grounded states, hands them to the ASP
programs through :mod:`cobt.asp` and turns the atoms that come back into the data classes below.
Actions are numbered 1..N: action a runs from boundary a−1 to boundary a.

Long because it validates the states, calls the logic and reads back four kinds of conflicts, reasons and repairs into data classes, each with its words.
"""

from __future__ import annotations

import dataclasses
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from cobt import asp
from cobt.errors import LogicError
from cobt.grounding import VALUES, VARIABLES, GroundedState
from cobt.records import JsonRecord, read_json

CONFLICT_KINDS = ("livelock", "no_change", "goal_not_reached", "flip_inside")
"""Conflict kinds, in the order they are listed for one action."""

REASON_KINDS = ("holds_before", "changed", "needed_by", "task_goal")
"""Reason kinds: why a precondition (holds_before) or an effect (the others) is there."""

answers_kept = asp.answers_kept
"""A block inside which the same condition facts are solved once (learning a skill, then storing
it with the reasons of its facts: :func:`cobt.asp.answers_kept`)."""


class StatesInputError(LogicError):
    """Grounded states (a JSON file or Python values) are malformed: names the state, key, value."""


@dataclass(frozen=True)
class ActionConditions:
    """The conditions of action ``index`` (1-based, boundary index−1 to index).

    ``pre``/``eff`` map a variable (g, o, e) to the value the condition asks for; only known
    values appear, an absent variable has no condition.
    """

    index: int
    pre: dict[str, str]
    eff: dict[str, str]


@dataclass(frozen=True)
class Conflict(JsonRecord):
    """A reason the chained tree of these conditions cannot work as demonstrated.

    ``kind`` one of :data:`CONFLICT_KINDS`; ``actions`` the 1-based actions involved; ``variables``
    the state variables involved; ``times`` the boundary times involved, seconds (boundary indices
    when no times were given); ``message`` says it in words.
    """

    kind: str
    actions: tuple[int, ...]
    variables: tuple[str, ...]
    times: tuple[float, ...]
    message: str


@dataclass(frozen=True)
class Reason:
    """Why condition ``variable`` = ``value`` of ``action`` (``role`` "pre" or "eff") is there.

    ``kind`` one of :data:`REASON_KINDS`; ``detail`` its data (JSON-ready): holds_before
    ``{"boundary", "time"}``, changed ``{"from", "boundaries", "times"}`` (``from`` None =
    unknown), needed_by ``{"action"}``, task_goal ``{"goal"}``; ``text`` says it in words;
    ``atom`` is the ``reason/5`` atom it was read from. Times are seconds (boundary indices when
    no times were given).
    """

    action: int
    role: str
    variable: str
    value: str
    kind: str
    detail: dict[str, Any]
    text: str
    atom: str = ""


@dataclass(frozen=True)
class ConditionSet:
    """Everything derived from one sequence of grounded states.

    ``entails`` the (variable, value, condition value) triples of the logic's ``entails/3``: a
    condition ``variable = condition value`` holds while the variable has ``value``;
    ``task_goal`` the (variable, value) the task aims at (``task_goal/2``). Both are read from
    ``logic/conditions.lp``, never re-coded.
    ``facts`` is the ASP text of the input facts (boundaries, times in milliseconds, known
    values, interior samples with consecutive repeats collapsed), as stored in the knowledge base.
    """

    actions: tuple[ActionConditions, ...]
    conflicts: tuple[Conflict, ...]
    reasons: tuple[Reason, ...]
    facts: str
    entails: tuple[tuple[str, str, str], ...] = ()
    task_goal: tuple[str, str] = ("o", "on_goal")

    def reasons_for(
        self, action: int, role: str | None = None, variable: str | None = None
    ) -> tuple[Reason, ...]:
        """The reasons of one action's conditions, optionally of one role and variable."""
        return tuple(
            r
            for r in self.reasons
            if r.action == action
            and (role is None or r.role == role)
            and (variable is None or r.variable == variable)
        )


@dataclass(frozen=True)
class Repair:
    """One smallest set of edits after which the chained tree can run (design §5).

    ``merges`` the boundaries dropped (the two actions meeting at each become one); ``drops``
    the (action, variable) effect conditions no longer checked, actions numbered as in the
    original demonstration (a merged action keeps the number of its last part). ``boundaries``
    the boundaries kept; ``conditions`` those of the repaired demonstration, its actions
    renumbered 1..M over the kept boundaries; ``text`` says the edits in words. ``accepted``
    the flips a merge put inside an action on purpose (a re-grasp merged into one grasp), and
    the retries of an action's own change (a re-grasp inside one pause, logic/conflicts.lp
    retry/2): the action runs as one motion, so they are left out of ``conditions.conflicts``;
    any other flip of a variable that flipped inside one of its parts already stays a conflict.
    """

    merges: tuple[int, ...]
    drops: tuple[tuple[int, str], ...]
    boundaries: tuple[int, ...]
    conditions: ConditionSet
    text: str
    accepted: tuple[Conflict, ...] = ()

    @property
    def cost(self) -> int:
        """The number of edits (what the repair minimises)."""
        return len(self.merges) + len(self.drops)


def derive_conditions(
    states: Sequence[GroundedState],
    times: Sequence[float] | None = None,
    inside: Sequence[Sequence[GroundedState]] | None = None,
    *,
    target: str | None = None,
    goal: str | None = None,
) -> ConditionSet:
    """Derive pre/effect conditions, conflicts and reasons (design §5).

    Args:
        states: the grounded state at each boundary 0..N (N ≥ 1 actions).
        times: the time of each boundary, seconds, non-decreasing; None = unknown.
        inside: ``inside[a-1]`` = the states grounded along segment a between its boundaries, in
            time order (for flip detection); None = not sampled.
        target, goal: object names, recorded in ``facts`` only.

    Raises:
        StatesInputError: fewer than 2 states, a value outside the domain, times or interior
            samples of the wrong length, times not finite or decreasing.
    """
    states, times, runs = _checked_input(states, times, inside)
    return _derive(states, times, runs, target=target, goal=goal)


def propose_repairs(
    states: Sequence[GroundedState],
    times: Sequence[float] | None = None,
    inside: Sequence[Sequence[GroundedState]] | None = None,
) -> tuple[Repair, ...]:
    """Every smallest repair of the livelocks and the actions that change nothing.

    Edits are merging two consecutive actions (dropping the boundary between them) and no
    longer checking one effect condition, one edit each; every repair with the fewest edits is
    returned, those with fewer dropped conditions first. A flip inside an action that is a
    retry of the action's own change (close, open, close in one grasp) is accepted, alone or
    with the edits; goal_not_reached and other flips are not repaired (they need another
    demonstration or segmentation). Empty when there is nothing to repair, or when no edits can
    repair it (the state never changes at all).

    Raises:
        StatesInputError: as :func:`derive_conditions`.
    """
    states, times, runs = _checked_input(states, times, inside)
    flipped = {
        (c.actions[0], c.variables[0])
        for c in _derive(states, times, runs).conflicts
        if c.kind == "flip_inside"
    }
    repairs = []
    for atoms in asp.solve_repairs(asp.condition_facts(states, times, runs)):
        merges = tuple(m.k for m in atoms.merges)
        drops = tuple((d.a, d.v) for d in atoms.drops)
        retries = {(r.a, r.v) for r in atoms.accepts}
        if not merges and not drops and not retries & flipped:
            return ()
        kept = tuple(k for k in range(len(states)) if k not in merges)
        renumbered = {k: i for i, k in enumerate(kept)}
        conditions = _derive(
            [states[k] for k in kept],
            None if times is None else [times[k] for k in kept],
            _merged_runs(states, runs, kept),
            drops=[(renumbered[a], v) for a, v in drops],
        )
        parts = {
            i: set(range(k0 + 1, k1 + 1))
            for i, (k0, k1) in enumerate(zip(kept[:-1], kept[1:], strict=True), 1)
        }
        made_by_merge = {
            (c.actions[0], c.variables[0])
            for c in conditions.conflicts
            if c.kind == "flip_inside"
            and len(parts[c.actions[0]]) > 1
            and not any((a, c.variables[0]) in flipped for a in parts[c.actions[0]])
        }
        # Retries the logic accepts, named by their action's last boundary as the atoms are.
        retried = {(renumbered[a], v) for a, v in retries}
        accepted = tuple(
            c
            for c in conditions.conflicts
            if c.kind == "flip_inside" and (c.actions[0], c.variables[0]) in made_by_merge | retried
        )
        conditions = dataclasses.replace(
            conditions, conflicts=tuple(c for c in conditions.conflicts if c not in accepted)
        )
        text = _repair_text(
            states, kept, drops, sorted((kept[a], v) for a, v in retried - made_by_merge)
        )
        repairs.append(Repair(merges, drops, kept, conditions, text, accepted))
    repairs.sort(key=lambda r: (len(r.drops), r.merges, r.drops))
    return tuple(repairs)


def derive_from_facts(facts: str, times: Sequence[float] | None = None) -> ConditionSet:
    """Conditions, conflicts and reasons derived again from stored facts (a skill's
    ``facts.lp``, the ``facts`` of a :class:`ConditionSet`); ``times`` the boundary times in
    seconds for the messages (None: boundary indices).

    Raises:
        LogicError: the facts are not valid ASP.
    """
    atoms = asp.solve_conditions(texts=[facts])
    clock = _Clock(None if times is None else [float(t) for t in times])
    return ConditionSet(
        _actions(atoms), _conflicts(atoms, clock), _reasons(atoms, clock), facts, *_domain(atoms)
    )


def load_states_json(path: str | Path) -> list[GroundedState]:
    """Grounded states from a JSON file: a list of ``{"g", "o", "e"}`` objects, null = unknown.

    Raises:
        StatesInputError: the file cannot be read, is not JSON, or a state is malformed.
    """
    path = Path(path)
    data = read_json(path, StatesInputError, "{path}: cannot read the states file: {why}")
    return states_from_json(data, str(path))


def states_from_json(data: Any, source: str = "states") -> list[GroundedState]:
    """Grounded states from decoded JSON (see :func:`load_states_json`); ``source`` names it."""
    example = '{"g": "close", "o": null, "e": "near"}'
    if not isinstance(data, list):
        raise StatesInputError(
            f"{source}: expected a JSON list of states like {example}, got {type(data).__name__}"
        )
    states = []
    for i, item in enumerate(data):
        if not isinstance(item, dict):
            raise StatesInputError(
                f"{source}: state {i} is {item!r}; expected an object like {example}"
            )
        for key in item:
            if key not in VARIABLES:
                raise StatesInputError(
                    f"{source}: state {i} has unknown key {key!r} (valid keys: g, o, e)"
                )
        for key in VARIABLES:
            if key not in item:
                raise StatesInputError(
                    f"{source}: state {i} has no key {key!r} (every state needs g, o and e; "
                    "null = unknown)"
                )
        states.append(GroundedState(item["g"], item["o"], item["e"]))
    states = _checked_states(states, source)
    _check_enough(states, source)
    return states


def parse_states(text: str, at_least: int = 2) -> list[GroundedState]:
    """Grounded states from the table notation of the design, the inverse of ``str(state)``:
    ``"(_,_,not_near) (close,_,near)"``, ``_`` = unknown, in the order g, o, e. ``at_least``
    states are required (2 for boundaries; 0 for the interior samples of a segment).

    Raises:
        StatesInputError: a state is not three comma-separated values, or a value is invalid.
    """
    states = []
    for i, token in enumerate(re.findall(r"\(([^()]*)\)", text)):
        values = [v.strip() for v in token.split(",")]
        if len(values) != len(VARIABLES):
            raise StatesInputError(
                f"state {i} ({token}) has {len(values)} value(s); 3 expected (g, o, e)"
            )
        states.append(GroundedState(*(None if v == "_" else v for v in values)))
    leftover = re.sub(r"\([^()]*\)", "", text).strip()
    if leftover:
        raise StatesInputError(f"{leftover!r} is not a state like (close,_,near)")
    states = _checked_states(states, "states")
    _check_enough(states, "states", at_least)
    return states


def conditions_to_json(cs: ConditionSet) -> dict[str, Any]:
    """``{"actions": [{"index", "pre", "eff"}], "conflicts": [Conflict.as_dict()]}``."""
    return {
        "actions": [{"index": a.index, "pre": dict(a.pre), "eff": dict(a.eff)} for a in cs.actions],
        "conflicts": [c.as_dict() for c in cs.conflicts],
    }


def format_table(cs: ConditionSet) -> str:
    """The pre/effect table of design §5 as plain text, the conflicts listed below it."""
    rows = [("action", "pre", "eff")]
    rows += [(str(a.index), _conditions_text(a.pre), _conditions_text(a.eff)) for a in cs.actions]
    widths = [max(len(row[i]) for row in rows) for i in range(3)]
    lines = [f"{row[0]:<{widths[0]}} | {row[1]:<{widths[1]}} | {row[2]}".rstrip() for row in rows]
    lines.insert(1, "-+-".join("-" * w for w in widths))
    if cs.conflicts:
        lines.append(f"\n{len(cs.conflicts)} conflict(s):")
        lines += [f"  {c.kind}: {c.message}" for c in cs.conflicts]
    else:
        lines.append("\nno conflicts")
    return "\n".join(lines)


def _derive(
    states: list[GroundedState],
    times: list[float] | None,
    runs: list[list[GroundedState]] | None,
    *,
    target: str | None = None,
    goal: str | None = None,
    drops: Sequence[tuple[int, str]] = (),
) -> ConditionSet:
    facts = asp.condition_facts(states, times, runs, target=target, goal=goal, drops=drops)
    atoms = asp.solve_conditions(facts)
    clock = _Clock(times)
    return ConditionSet(
        actions=_actions(atoms),
        conflicts=_conflicts(atoms, clock),
        reasons=_reasons(atoms, clock),
        facts=asp.facts_text(facts),
        entails=_domain(atoms)[0],
        task_goal=_domain(atoms)[1],
    )


def _merged_runs(
    states: list[GroundedState], runs: list[list[GroundedState]] | None, kept: tuple[int, ...]
) -> list[list[GroundedState]]:
    """The interior of each action of the repaired demonstration: the interiors of its parts
    and the dropped boundaries between them, in time order."""
    merged = []
    for k0, k1 in zip(kept[:-1], kept[1:], strict=True):
        interior: list[GroundedState] = []
        for a in range(k0 + 1, k1 + 1):
            if runs is not None:
                interior.extend(runs[a - 1])
            if a < k1:
                interior.append(states[a])
        merged.append(_interior_runs(states[k0], interior, states[k1]))
    return merged


def _repair_text(
    states: list[GroundedState],
    kept: tuple[int, ...],
    drops: tuple[tuple[int, str], ...],
    retries: Sequence[tuple[int, str]] = (),
) -> str:
    """The edits in words, actions numbered as in the original demonstration; ``retries`` the
    (action, variable) flips accepted that no merge made."""
    first = {k1: k0 + 1 for k0, k1 in zip(kept[:-1], kept[1:], strict=True) if k1 - k0 > 1}

    def name(a: int) -> str:
        return f"actions {first[a]}–{a}" if a in first else f"action {a}"

    parts = [
        f"merge actions {', '.join(str(b) for b in range(start, last))} and {last} into one"
        for last, start in first.items()
    ]
    parts += [f"stop checking the effect {v}={states[a].value(v)} of {name(a)}" for a, v in drops]
    parts += [
        f"run {name(a)} as one motion to {v}={states[a].value(v)}, leaving out the retry of {v} "
        "inside it"
        for a, v in retries
    ]
    return "; ".join(parts)


# --- validation ------------------------------------------------------------------------------


def _checked_input(
    states: Sequence[GroundedState],
    times: Sequence[float] | None,
    inside: Sequence[Sequence[GroundedState]] | None,
) -> tuple[list[GroundedState], list[float] | None, list[list[GroundedState]] | None]:
    """Validated states and times, and the interior samples as runs (see _interior_runs)."""
    states = _checked_states(states, "states")
    _check_enough(states, "states")
    times = _checked_times(times, len(states))
    if inside is None:
        return states, times, None
    if len(inside) != len(states) - 1:
        raise StatesInputError(
            f"inside has {len(inside)} segment(s); {len(states) - 1} expected "
            f"(one per action between {len(states)} states)"
        )
    runs = [
        _interior_runs(states[a - 1], _checked_states(segment, f"inside[{a - 1}]"), states[a])
        for a, segment in enumerate(inside, start=1)
    ]
    return states, times, runs


def _checked_states(states: Sequence[GroundedState], source: str) -> list[GroundedState]:
    states = list(states)
    for i, state in enumerate(states):
        if not isinstance(state, GroundedState):
            raise StatesInputError(f"{source}: state {i} is {state!r}, not a GroundedState")
        for variable in VARIABLES:
            value = state.value(variable)
            if value is not None and value not in VALUES[variable]:
                valid = ", ".join(repr(v) for v in VALUES[variable])
                raise StatesInputError(
                    f"{source}: state {i}: {variable} = {value!r} is not a valid value "
                    f"(valid: {valid} or null for unknown)"
                )
    return states


def _check_enough(states: list[GroundedState], source: str, at_least: int = 2) -> None:
    if len(states) < at_least:
        raise StatesInputError(
            f"{source}: {len(states)} state(s); at least {at_least} are needed "
            "(an action runs from one boundary to the next)"
        )


def _checked_times(times: Sequence[float] | None, n_states: int) -> list[float] | None:
    if times is None:
        return None
    times = [float(t) for t in times]
    if len(times) != n_states:
        raise StatesInputError(
            f"times has {len(times)} value(s); {n_states} expected (one per state)"
        )
    for k, t in enumerate(times):
        if not math.isfinite(t):
            raise StatesInputError(f"times[{k}] = {t} is not finite")
        if k > 0 and t < times[k - 1]:
            raise StatesInputError(
                f"times[{k}] = {t} s is before times[{k - 1}] = {times[k - 1]} s "
                "(boundary times must be non-decreasing)"
            )
    return times


def _interior_runs(
    before: GroundedState, samples: list[GroundedState], after: GroundedState
) -> list[GroundedState]:
    """The interior samples with consecutive repeats collapsed, including repeats of the
    boundary states: flips are decided by the order of distinct values only, and a recording
    at hundreds of hertz would otherwise ground thousands of identical points."""
    runs: list[GroundedState] = []
    previous = before
    for sample in samples:
        if sample != previous:
            runs.append(sample)
            previous = sample
    if runs and runs[-1] == after:
        runs.pop()
    return runs


# --- reading the atoms back ------------------------------------------------------------------


def _value(x: str) -> str | None:
    return None if x == asp.UNKNOWN else x


def _shown(x: str | None) -> str:
    return "unknown" if x is None else x


def _ordered(conditions: dict[str, str]) -> dict[str, str]:
    return {v: conditions[v] for v in VARIABLES if v in conditions}


def _conditions_text(conditions: dict[str, str]) -> str:
    return ", ".join(f"{v}={x}" for v, x in conditions.items()) or "-"


class _Clock:
    """Boundary times for messages: seconds when known, else the boundary index."""

    def __init__(self, times: list[float] | None) -> None:
        self.times = times

    def at(self, k: int) -> float:
        return self.times[k] if self.times is not None else float(k)

    def point(self, k: int) -> str:
        return f"t={self.times[k]:.2f} s" if self.times is not None else f"boundary {k}"

    def span(self, k0: int, k1: int) -> str:
        if self.times is None:
            return f"boundaries {k0}–{k1}"
        return f"t={self.times[k0]:.2f}–{self.times[k1]:.2f} s"


def _domain(atoms: asp.ConditionAtoms) -> tuple[tuple[tuple[str, str, str], ...], tuple[str, str]]:
    """The entailment triples and the task goal the logic derived."""
    entails = tuple((str(e.v), str(e.y), str(e.x)) for e in atoms.entails)
    (goal,) = atoms.task_goal
    return entails, (str(goal.v), str(goal.g))


def _actions(atoms: asp.ConditionAtoms) -> tuple[ActionConditions, ...]:
    pre: dict[int, dict[str, str]] = {s.a: {} for s in atoms.starts}
    eff: dict[int, dict[str, str]] = {s.a: {} for s in atoms.starts}
    for p in atoms.pre:
        pre[p.a][p.v] = p.x
    for e in atoms.eff:
        eff[e.a][e.v] = e.x
    return tuple(ActionConditions(a, _ordered(pre[a]), _ordered(eff[a])) for a in sorted(pre))


def _conflicts(atoms: asp.ConditionAtoms, clock: _Clock) -> tuple[Conflict, ...]:
    start = {s.a: s.k for s in atoms.starts}
    following = {k: a for a, k in start.items()}
    conflicts = []
    c: asp.Livelock | asp.NoChange | asp.GoalNotReached | asp.FlipInside  # one loop per kind
    for c in atoms.livelock:
        b = following[c.a]
        conflicts.append(
            Conflict(
                "livelock",
                (c.a, b),
                (c.v,),
                (clock.at(start[c.a]), clock.at(c.a), clock.at(b)),
                f"action {c.a} ({clock.span(start[c.a], c.a)}) achieves {c.v}={c.x}, but "
                f"action {b} ({clock.span(c.a, b)}) changes {c.v} to {c.y}: while action {b} "
                f"runs, the tree sees action {c.a}'s effect broken and re-runs action {c.a} "
                "forever",
            )
        )
    for c in atoms.no_change:
        conflicts.append(
            Conflict(
                "no_change",
                (c.a,),
                (),
                (clock.at(start[c.a]), clock.at(c.a)),
                f"action {c.a} ({clock.span(start[c.a], c.a)}) changes no state variable, so "
                "nothing tells when it is done",
            )
        )
    for c in atoms.goal_not_reached:
        conflicts.append(
            Conflict(
                "goal_not_reached",
                (c.a,),
                (c.v,),
                (clock.at(c.a),),
                f"the last action {c.a} ends with {c.v}={c.x} at {clock.point(c.a)}: the target "
                "never reaches its goal (on_goal)",
            )
        )
    for c in atoms.flip_inside:
        conflicts.append(
            Conflict(
                "flip_inside",
                (c.a,),
                (c.v,),
                (clock.at(start[c.a]), clock.at(c.a)),
                f"inside action {c.a} ({clock.span(start[c.a], c.a)}) {c.v} goes {c.x} → {c.y} "
                f"→ {c.x}: two actions may have been merged into one segment",
            )
        )
    kind_order = {kind: i for i, kind in enumerate(CONFLICT_KINDS)}
    variable_order = {v: i for i, v in enumerate(VARIABLES)}
    conflicts.sort(
        key=lambda c: (
            c.actions,
            kind_order[c.kind],
            tuple(variable_order[v] for v in c.variables),
        )
    )
    return tuple(conflicts)


def _reasons(atoms: asp.ConditionAtoms, clock: _Clock) -> tuple[Reason, ...]:
    reasons = []
    for r in atoms.reasons:
        condition = f"{r.v}={r.x}"
        why = r.why
        detail: dict[str, Any]
        if isinstance(why, asp.WhyHoldsBefore):
            kind = "holds_before"
            detail = {"boundary": why.k, "time": clock.at(why.k)}
            text = f"{condition} holds at {clock.point(why.k)}, when action {r.a} starts"
        elif isinstance(why, asp.WhyChanged):
            kind = "changed"
            previous = _value(why.previous)
            detail = {
                "from": previous,
                "boundaries": [why.k0, why.k1],
                "times": [clock.at(why.k0), clock.at(why.k1)],
            }
            text = (
                f"{r.v} changed from {_shown(previous)} to {r.x} during action {r.a} "
                f"({clock.span(why.k0, why.k1)})"
            )
        elif isinstance(why, asp.WhyNeededBy):
            kind = "needed_by"
            detail = {"action": why.b}
            text = f"action {why.b} needs {condition} to start and does not change {r.v}"
        else:
            kind = "task_goal"
            detail = {"goal": r.x}
            text = (
                f"action {r.a} is the last action and {condition} is the target's final "
                "relation, the task goal"
            )
        reasons.append(Reason(r.a, str(r.role), r.v, r.x, kind, detail, text, str(r.raw)))
    role_order = {"pre": 0, "eff": 1}
    variable_order = {v: i for i, v in enumerate(VARIABLES)}
    kind_order = {kind: i for i, kind in enumerate(REASON_KINDS)}
    reasons.sort(
        key=lambda r: (r.action, role_order[r.role], variable_order[r.variable], kind_order[r.kind])
    )
    return tuple(reasons)
