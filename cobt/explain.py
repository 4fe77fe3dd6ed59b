"""Explanations (design §5): why each pre/effect condition of a skill is there, and why an
absent one is not, in words and as atoms.

The reasons come from the logic: ``logic/explanations.lp`` (why a condition is there) and
``logic/why_not.lp`` (why one is absent), solved again over the facts the skill's conditions
were derived from (``facts.lp`` in the knowledge base). This module adds what the grounding
measured at the boundaries (:class:`~cobt.skill.Measurements`, taken at learn time by
:func:`measure`) to say it in a robotics engineer's words: "the end effector came within 5 cm
of the cube (measured 0.8 cm, threshold 5 cm)".
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

from . import asp
from .conditions import Conflict, Reason, derive_from_facts
from .errors import LogicError
from .grounding import VALUES, VARIABLES
from .records import JsonRecord, as_json_dict
from .skill import AppliedRepair, Skill


class ExplanationError(LogicError):
    """An explanation cannot be given: the action or condition asked about is malformed, or
    the stored skill no longer agrees with its facts."""


@dataclass(frozen=True)
class Because(JsonRecord):
    """One reason for a condition, or for its absence.

    ``kind`` a reason kind of ``logic/explanations.lp`` (holds_before, changed, needed_by,
    task_goal) or a Why of ``logic/why_not.lp`` (present, unchanged, next_changes, …);
    ``atom`` the ``reason/5`` or ``why_not/5`` atom it was read from; ``text`` in words, with
    the measurements behind it when the skill has them.
    """

    kind: str
    atom: str
    text: str


@dataclass(frozen=True)
class ConditionExplanation:
    """Why condition ``variable`` = ``value`` (``role`` "pre" or "eff") of ``action`` is there;
    ``atom`` the condition as an atom, ``pre(A,V,X)`` or ``eff(A,V,X)``; at least one reason."""

    action: int
    role: str
    variable: str
    value: str
    atom: str
    reasons: tuple[Because, ...]

    def as_dict(self) -> dict[str, Any]:
        return as_json_dict(self, skip=("action",))


@dataclass(frozen=True)
class ActionExplanation(JsonRecord):
    """The explained conditions of action ``index`` (``t_start``–``t_end`` seconds) and the
    conflicts it takes part in."""

    index: int
    label: str
    t_start: float
    t_end: float
    conditions: tuple[ConditionExplanation, ...]
    conflicts: tuple[Conflict, ...]


@dataclass(frozen=True)
class SkillExplanation(JsonRecord):
    """Why every condition of a skill (or of one action) is there, and the repairs applied."""

    skill: str
    target: str
    goal: str
    actions: tuple[ActionExplanation, ...]
    repairs: tuple[AppliedRepair, ...]

    def text(self) -> str:
        lines = [f"skill {self.skill}: target {self.target}, goal {self.goal}"]
        for a in self.actions:
            lines.append(f"\naction {a.index} {a.label} (t={a.t_start:.2f}–{a.t_end:.2f} s)")
            for c in a.conditions:
                lines.append(f"  {c.role} {c.variable}={c.value}   {c.atom}")
                for r in c.reasons:
                    lines += [f"    - {r.text}", f"      {r.atom}"]
            lines += [f"  conflict [{c.kind}] {c.message}" for c in a.conflicts]
        lines += _repairs_text(self.repairs)
        return "\n".join(lines)


@dataclass(frozen=True)
class WhyNotAnswer(JsonRecord):
    """Why ``atom`` (``pre(A,V,X)`` or ``eff(A,V,X)``) is not a condition of ``skill``;
    ``present`` True when it is one after all (then ``reasons`` say why it is there)."""

    skill: str
    atom: str
    present: bool
    reasons: tuple[Because, ...]

    def text(self) -> str:
        verdict = "is" if self.present else "is not"
        lines = [f"{self.atom} {verdict} a condition of skill {self.skill}:"]
        for r in self.reasons:
            lines += [f"  - {r.text}", f"    {r.atom}"]
        return "\n".join(lines)


# --- why a condition is there ----------------------------------------------------------------


def explain(skill: Skill, action: int | None = None) -> SkillExplanation:
    """Why every pre and effect condition of ``skill`` (or of ``action`` only) is there.

    Raises:
        ExplanationError: ``action`` is not an action of the skill, or a stored condition has
            no reason in the derivation from the skill's facts (a stale skill: re-learn it).
    """
    if action is not None and not 1 <= action <= len(skill.actions):
        raise ExplanationError(
            f"skill {skill.name!r} has no action {action}: its actions are 1–{len(skill.actions)}"
        )
    derived = derive_from_facts(skill.facts, skill.times)
    words = _Words(skill)
    actions = []
    for a in skill.actions:
        if action is not None and a.index != action:
            continue
        conditions = []
        for role, stored in (("pre", a.pre), ("eff", a.eff)):
            for v in VARIABLES:
                if v not in stored:
                    continue
                reasons = [r for r in derived.reasons_for(a.index, role, v) if r.value == stored[v]]
                if not reasons:
                    raise ExplanationError(
                        f"skill {skill.name!r}: the stored condition {role} {v}={stored[v]} of "
                        f"action {a.index} is not derived from the skill's facts; re-learn it"
                    )
                conditions.append(
                    ConditionExplanation(
                        a.index,
                        role,
                        v,
                        stored[v],
                        _condition_atom(a.index, role, v, stored[v]),
                        tuple(Because(r.kind, r.atom, words.reason(r)) for r in reasons),
                    )
                )
        conflicts = tuple(c for c in skill.conflicts if a.index in c.actions)
        actions.append(
            ActionExplanation(a.index, a.label, a.t_start, a.t_end, tuple(conditions), conflicts)
        )
    return SkillExplanation(skill.name, skill.target, skill.goal, tuple(actions), skill.repairs)


# --- why a condition is not there ------------------------------------------------------------

_ATOM_RE = re.compile(r"^\s*(\w+)\s*\(\s*(-?\d+)\s*,\s*(\w+)\s*,\s*(\w+)\s*\)\s*\.?\s*$")


def parse_condition(text: str) -> tuple[str, int, str, str]:
    """``(role, action, variable, value)`` from a condition atom ``eff(3,g,close)``.

    Raises:
        ExplanationError: not an atom ``pre(A,V,X)`` / ``eff(A,V,X)`` with a state variable and
            one of its values.
    """
    m = _ATOM_RE.match(text)
    if m is None:
        raise ExplanationError(
            f"{text!r} is not a condition atom; expected pre(A,V,X) or eff(A,V,X), "
            "e.g. eff(3,g,close)"
        )
    role, a, v, x = m[1], int(m[2]), m[3], m[4]
    if role not in ("pre", "eff"):
        raise ExplanationError(f"{text!r}: {role!r} is not a condition; use pre or eff")
    if a < 1:
        raise ExplanationError(f"{text!r}: action {a} does not exist; actions count from 1")
    if v not in VARIABLES:
        raise ExplanationError(
            f"{text!r}: {v!r} is not a state variable (valid: {', '.join(VARIABLES)})"
        )
    if x not in VALUES[v]:
        raise ExplanationError(
            f"{text!r}: {x!r} is not a value of {v} (valid: {', '.join(VALUES[v])})"
        )
    return role, a, v, x


def why_not(skill: Skill, condition: str) -> WhyNotAnswer:
    """Why ``condition`` (``eff(3,g,close)``, ``pre(2,o,on_goal)``) is not a condition of
    ``skill``, derived in ``logic/why_not.lp`` from the skill's facts; when it is one after
    all, why it is there.

    Raises:
        ExplanationError: ``condition`` is malformed (see :func:`parse_condition`).
    """
    role, a, v, x = parse_condition(condition)
    atom = _condition_atom(a, role, v, x)
    answers = asp.solve_why_not(asp.Ask(a=a, role=role, v=v, x=x), [skill.facts])
    if any(isinstance(w.why, asp.WhyNotPresent) for w in answers):
        conditions = explain(skill, a).actions[0].conditions
        found = [c for c in conditions if c.role == role and c.variable == v]
        return WhyNotAnswer(skill.name, atom, True, found[0].reasons if found else ())
    order = {kind: i for i, kind in enumerate(asp.WHY_NOT_KINDS)}
    ordered = sorted(answers, key=lambda w: order[type(w.why)])
    words = _Words(skill)
    reasons = tuple(Because(type(w.why).meta.name, str(w.raw), words.why_not(w)) for w in ordered)
    return WhyNotAnswer(skill.name, atom, False, reasons)


# --- the words -------------------------------------------------------------------------------


def _condition_atom(a: int, role: str, v: str, x: str) -> str:
    kind = asp.Pre if role == "pre" else asp.Eff
    return str(kind(a=a, v=v, x=x).raw)


def _cm(metres: float) -> str:
    return f"{metres * 100:.1f} cm"


class _Words:
    """Reasons in words for one skill, quoting its measurements when it has them."""

    def __init__(self, skill: Skill) -> None:
        self.skill = skill
        self.m = skill.measurements
        self.th = skill.grounder.threshold
        self.threshold = f"{self.th * 100:g} cm"

    def at(self, k: int) -> str:
        return f"boundary {k}, t={self.skill.times[k]:.2f} s"

    def subject(self, v: str) -> str:
        return {"g": "the gripper", "o": f"the {self.skill.target}", "e": "the end effector"}[v]

    # Reasons of explanations.lp -----------------------------------------------------------

    def reason(self, r: Reason) -> str:
        a, v, x = r.action, r.variable, r.value
        if r.kind == "holds_before":
            k = r.detail["boundary"]
            return _joined(f"holds when action {a} starts ({self.at(k)})", self.state(k, v))
        if r.kind == "changed":
            k0, k1 = r.detail["boundaries"]
            was = r.detail["from"] or "unknown"
            return _joined(
                f"changed during action {a} between t={self.skill.times[k0]:.2f} and "
                f"{self.skill.times[k1]:.2f} s ({v} was {was})",
                self.change(k0, k1, v, x),
            )
        if r.kind == "needed_by":
            b = r.detail["action"]
            return f"needed by action {b} (its precondition {v}={x}), which does not change {v}"
        if x == "on_goal":
            return f"the task goal: the {self.skill.target} on its goal (the {self.skill.goal})"
        return (
            f"the task goal: the {self.skill.target}'s final relation to the {self.skill.goal} "
            f"({v}={x}, short of on_goal)"
        )

    def state(self, k: int, v: str) -> str:
        """What was measured at boundary k that gives v its value there ('' without data)."""
        if self.m is None:
            return ""
        x = self.skill.states[k].value(v)
        target, goal = self.skill.target, self.skill.goal
        if v == "e":
            d = self.m.ee_target[k]
            how = f"within {self.threshold}" if x == "near" else f"farther than {self.threshold}"
            return f"the end effector is {_cm(d)} from the {target} ({how})"
        if v == "o":
            d, d0 = self.m.target_goal[k], self.m.target_goal_start
            where = f"the {target} is {_cm(d)} from its goal position on the {goal}"
            if x == "on_goal":
                return f"{where} (within {self.threshold})"
            if x == "near":
                return f"{where}, at least {self.threshold} closer than at the start ({_cm(d0)})"
            return (
                f"{where}: not within {self.threshold}, nor {self.threshold} closer than at the "
                f"start ({_cm(d0)})"
            )
        t = self.skill.times[k]
        before = [(te, ve) for te, ve in self.m.gripper_events if te < t]
        if not before:
            return "the gripper has not opened or closed yet"
        te, ve = before[-1]
        verb = "closed" if ve == "close" else "opened"
        return f"the gripper last {verb} at t={te:.2f} s (closedness {self.m.gripper[k]:.2f})"

    def change(self, k0: int, k1: int, v: str, x: str) -> str:
        """What was measured that changed v to x between boundaries k0 and k1."""
        if self.m is None:
            return ""
        target, goal, th = self.skill.target, self.skill.goal, self.threshold
        if v == "e":
            d = _cm(self.m.ee_target[k1])
            if x == "near":
                return f"the end effector came within {th} of the {target} (measured {d}, threshold {th})"
            return f"the end effector moved more than {th} away from the {target} (measured {d}, threshold {th})"
        if v == "o":
            d = _cm(self.m.target_goal[k1])
            if x == "on_goal":
                return (
                    f"the {target} came within {th} of its goal position on the {goal} "
                    f"(measured {d}, threshold {th})"
                )
            return (
                f"the {target} came at least {th} closer to its goal position on the {goal} than "
                f"at the start (measured {d}, {_cm(self.m.target_goal_start)} at the start)"
            )
        t0, t1 = self.skill.times[k0], self.skill.times[k1]
        during = [(te, ve) for te, ve in self.m.gripper_events if t0 <= te < t1]
        verb = "closed" if x == "close" else "opened"
        when = f" at t={during[-1][0]:.2f} s" if during else ""
        text = (
            f"the gripper {verb}{when} (closedness {self.m.gripper[k0]:.2f} → "
            f"{self.m.gripper[k1]:.2f}"
        )
        if len(during) > 1:
            events = ", ".join(f"{ve} at {te:.2f} s" for te, ve in during)
            text += f"; gripper events during the action: {events}"
        return text + ")"

    # Whys of why_not.lp -------------------------------------------------------------------

    def why_not(self, w: asp.WhyNot) -> str:
        a, v, x = w.a, w.v, w.x
        match w.why:
            case asp.WhyNotNoAction(n=n):
                return f"action {a} does not exist: the skill has actions 1–{n}"
            case asp.WhyNotEntailedBy(y=y):
                role = "precondition" if w.role == "pre" else "effect"
                return (
                    f"action {a} has the {role} {v}={y} instead, which entails {v}={x} "
                    f"(a condition {v}={x} holds while {v}={y})"
                )
            case asp.WhyNotStartsOther(k=k, y=y):
                return _joined(
                    f"{v} is {y}, not {x}, when action {a} starts ({self.at(k)})",
                    self.state(k, v),
                )
            case asp.WhyNotEndsOther(k=k, y=y):
                return _joined(
                    f"{v} is {y}, not {x}, when action {a} ends ({self.at(k)}), so action "
                    f"{a} neither achieves {v}={x}, nor hands it on, nor is it the task goal",
                    self.state(k, v),
                )
            case asp.WhyNotDropped():
                repaired = "; ".join(r.text for r in self.skill.repairs) or "a repair"
                return f"a repair stopped checking action {a}'s effect on {v} ({repaired})"
            case asp.WhyNotUnchanged(k=k):
                return (
                    f"{v} does not change during action {a}: it is already {x} when action {a} "
                    f"starts ({self.at(k)})"
                )
            case asp.WhyNotLast():
                return f"action {a} is the last action, so no next action needs {v}={x}"
            case asp.WhyNotNextChanges(b=b, y=y):
                return (
                    f"action {b} changes {v} (to {y}), so {v}={x} is not needed by action {b}: "
                    f"kept as action {a}'s effect, action {b} would break it while action {a}'s "
                    "tree checks it"
                )
            case asp.WhyNotNotLast(b=b):
                return (
                    f"{v} is the task goal's variable, but action {a} is not the last action "
                    f"(action {b} follows)"
                )
            case asp.WhyNotGoalOn(w=goal_variable):
                return (
                    f"the task goal is on {goal_variable} ({self.subject(goal_variable)}), "
                    f"not on {v}"
                )
        raise ExplanationError(f"why_not.lp gave a reason this CoBT cannot word: {w.raw}")


def _joined(head: str, measured: str) -> str:
    return f"{head}: {measured}" if measured else head


def _repairs_text(repairs: Sequence[AppliedRepair]) -> list[str]:
    lines = []
    for r in repairs:
        lines.append(f"\nrepaired when learned (cost {r.cost}): {r.text}")
        lines.append(
            f"  because the demonstration as segmented had {len(r.conflicts)} conflict(s):"
        )
        lines += [f"  [{c.kind}] {c.message}" for c in r.conflicts]
        if r.accepted:
            lines.append(
                "  accepted inside one action, which runs as one motion (put there by a merge, "
                "or a retry of a change; not a conflict):"
            )
            lines += [f"  [{c.kind}] {c.message}" for c in r.accepted]
    return lines


def repair_report(skill: Skill) -> str:
    """What ``cobt learn --repair`` did to ``skill`` and why, and what it could not repair."""
    lines = _repairs_text(skill.repairs)
    if skill.conflicts:
        kinds = ", ".join(sorted({c.kind for c in skill.conflicts}))
        lines.append(
            f"\nnot repaired: {kinds}; a repair merges actions and drops conditions, a goal not "
            "reached or a flip inside an action needs a new demonstration"
        )
    return "\n".join(lines).lstrip("\n")
