"""The learned skill: what learning produces, the knowledge base stores and the tree executes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .conditions import Conflict, Repair
from .grounding import GroundedState, Grounder, Measurements
from .primitives import Primitive
from .segmentation import SegmentationTrace


@dataclass(frozen=True)
class LearnedAction:
    """Action ``index`` (1-based) from boundary index−1 to index: samples ``start..end`` of the
    demonstration, ``t_start``/``t_end`` seconds, its conditions and its primitive."""

    index: int
    start: int
    end: int
    t_start: float
    t_end: float
    pre: dict[str, str]
    eff: dict[str, str]
    primitive: Primitive

    @property
    def label(self) -> str:
        return action_label(self.pre, self.eff)


@dataclass(frozen=True)
class AppliedRepair:
    """A repair of the conditions applied when the skill was learned (``cobt learn --repair``).

    ``merged`` the sample indices of the boundaries dropped (the actions meeting there became
    one), ``merged_times`` their seconds; ``drops`` the (action, variable) effect conditions no
    longer checked, actions numbered as in the repaired skill; ``boundaries_before`` the
    boundaries (sample indices) as segmented; ``conflicts`` those of the demonstration as
    segmented, the reason for the repair; ``text`` the edits in words (actions numbered as
    segmented); ``cost`` the number of edits, the smallest the logic found; ``accepted`` the
    flips the merges put inside an action on purpose, and the retries of a change inside one
    action (a re-grasp), which the action replays once (not conflicts of the skill).
    """

    merged: tuple[int, ...]
    merged_times: tuple[float, ...]
    drops: tuple[tuple[int, str], ...]
    boundaries_before: tuple[int, ...]
    conflicts: tuple[Conflict, ...]
    text: str
    cost: int
    accepted: tuple[Conflict, ...] = ()

    @classmethod
    def of(cls, repair: Repair, boundaries, times, conflicts) -> AppliedRepair:
        """The record of ``repair`` applied to a demonstration segmented at ``boundaries``
        (sample indices) at ``times`` (seconds), whose conditions had ``conflicts``."""
        renumbered = {k: i for i, k in enumerate(repair.boundaries)}
        return cls(
            merged=tuple(int(boundaries[k]) for k in repair.merges),
            merged_times=tuple(float(times[k]) for k in repair.merges),
            drops=tuple((renumbered[a], v) for a, v in repair.drops),
            boundaries_before=tuple(int(b) for b in boundaries),
            conflicts=tuple(conflicts),
            text=repair.text,
            cost=repair.cost,
            accepted=repair.accepted,
        )

    def as_dict(self) -> dict[str, Any]:
        return {
            "merged": list(self.merged),
            "merged_times": list(self.merged_times),
            "drops": [[a, v] for a, v in self.drops],
            "boundaries_before": list(self.boundaries_before),
            "conflicts": [c.as_dict() for c in self.conflicts],
            "text": self.text,
            "cost": self.cost,
            "accepted": [c.as_dict() for c in self.accepted],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> AppliedRepair:
        return cls(
            tuple(int(k) for k in d["merged"]),
            tuple(float(t) for t in d["merged_times"]),
            tuple((int(a), str(v)) for a, v in d["drops"]),
            tuple(int(b) for b in d["boundaries_before"]),
            _conflicts(d["conflicts"]),
            str(d["text"]),
            int(d["cost"]),
            _conflicts(d.get("accepted", ())),
        )


TREE_KINDS = ("fallback", "sequence", "parallel", "condition", "completed", "action")


@dataclass(frozen=True)
class TreeSpec:
    """One node of a stored tree structure (a tree imported from edited XML, ``cobt tree import``).

    ``kind`` one of TREE_KINDS: ``fallback``/``sequence`` (reactive, memoryless), ``parallel``
    (success on all) with ``children``; ``condition`` checks ``variable=value``; ``completed`` and
    ``action`` refer to action ``action`` (1-based index of the skill's actions). ``name`` the node's
    name ("" for the default name).
    """

    kind: str
    name: str = ""
    children: tuple[TreeSpec, ...] = ()
    variable: str = ""
    value: str = ""
    action: int = 0

    def as_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"kind": self.kind}
        if self.name:
            d["name"] = self.name
        if self.kind in ("fallback", "sequence", "parallel"):
            d["children"] = [c.as_dict() for c in self.children]
        elif self.kind == "condition":
            d["variable"], d["value"] = self.variable, self.value
        else:
            d["action"] = self.action
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> TreeSpec:
        kind = str(d["kind"])
        if kind not in TREE_KINDS:
            raise ValueError(f"tree node kind {kind!r} is not one of {', '.join(TREE_KINDS)}")
        return cls(
            kind,
            str(d.get("name", "")),
            tuple(cls.from_dict(c) for c in d.get("children", ())),
            str(d.get("variable", "")),
            str(d.get("value", "")),
            int(d.get("action", 0)),
        )


@dataclass(frozen=True)
class Skill:
    """A skill learned from one demonstration (the paper's memory entry, keyed by target object).

    ``target`` and ``goal`` are the roles of its ``grounder`` (the objects it carries and places
    on). ``boundaries`` sample indices of the demonstration, ``times`` their seconds, ``states`` the
    grounded state at each boundary; ``facts`` the ASP facts the conditions were derived from;
    ``measurements`` the distances behind the states (None for skills stored without them);
    ``repairs`` the repairs applied at learn time (empty: none); ``entails`` and ``task_goal``
    the domain knowledge the logic derived with the conditions (:class:`ConditionSet`). ``tree`` a stored tree structure
    that replaces the chained tree of the actions (None: the chain, design §6). ``warnings``
    what the checks for sense said of the demonstration (:func:`cobt.demonstration.check_sense`),
    one sentence each; empty for a clean one and for skills stored before warnings were kept.
    ``trace`` what the segmentation figure draws (set by learning and stored beside skill.json;
    None on a skill loaded from the knowledge base: :meth:`KnowledgeBase.trace` reads it).
    """

    name: str
    source: str
    n_samples: int
    boundaries: tuple[int, ...]
    times: tuple[float, ...]
    states: tuple[GroundedState, ...]
    actions: tuple[LearnedAction, ...]
    conflicts: tuple[Conflict, ...]
    grounder: Grounder
    facts: str
    objects: tuple[str, ...]
    timing_s: dict[str, float] = field(default_factory=dict)
    source_sha256: str = ""
    created: str = ""
    measurements: Measurements | None = None
    repairs: tuple[AppliedRepair, ...] = ()
    entails: tuple[tuple[str, str, str], ...] = ()
    task_goal: tuple[str, str] = ("o", "on_goal")
    tree: TreeSpec | None = None
    warnings: tuple[str, ...] = ()
    trace: SegmentationTrace | None = field(default=None, compare=False, repr=False)

    @property
    def target(self) -> str:
        return self.grounder.roles.target

    @property
    def goal(self) -> str:
        return self.grounder.roles.goal

    @property
    def conflicted(self) -> bool:
        return bool(self.conflicts)

    def accepted_values(self, variable: str, value: str) -> frozenset[str]:
        """The values of ``variable`` under which the condition ``variable = value`` holds, as
        the logic's ``entails/3`` says (o = on_goal entails o = near)."""
        return frozenset(y for v, y, x in self.entails if v == variable and x == value)

    def satisfies(self, state: GroundedState, variable: str, value: str) -> bool:
        """Whether ``state`` meets the condition ``variable = value`` of this skill."""
        return state.value(variable) in self.accepted_values(variable, value)


def skill_summary(skill: Skill) -> dict[str, Any]:
    """The JSON summary of a learned skill (``cobt learn --json``, the planner's ``learn``)."""
    return {
        "skill": skill.name,
        "target": skill.target,
        "goal": skill.goal,
        "n_samples": skill.n_samples,
        "boundaries": list(skill.boundaries),
        "states": [s.as_dict() for s in skill.states],
        "actions": [
            {
                "index": a.index,
                "label": a.label,
                "start": a.start,
                "end": a.end,
                "t_start": round(a.t_start, 4),
                "t_end": round(a.t_end, 4),
                "pre": a.pre,
                "eff": a.eff,
                "relative_object": a.primitive.relative_object,
            }
            for a in skill.actions
        ],
        "conflicts": [c.as_dict() for c in skill.conflicts],
        "repairs": [r.as_dict() for r in skill.repairs],
        "warnings": list(skill.warnings),
        "timing_s": skill.timing_s,
    }


def _conflicts(records) -> tuple[Conflict, ...]:
    return tuple(
        Conflict(
            c["kind"], tuple(c["actions"]), tuple(c["variables"]), tuple(c["times"]), c["message"]
        )
        for c in records
    )


def action_label(pre: dict[str, str], eff: dict[str, str]) -> str:
    """A human name for an action from what it changes (reach, grasp, transport, release, …)."""
    changes = {v: x for v, x in eff.items() if pre.get(v) != x}
    if changes.get("g") == "close":
        return "grasp"
    if changes.get("g") == "open":
        return "release"
    if "o" in changes:
        return "transport" if pre.get("o") is None else "place"
    if changes.get("e") == "near":
        return "reach"
    if changes.get("e") == "not_near":
        return "retreat"
    return "move"
