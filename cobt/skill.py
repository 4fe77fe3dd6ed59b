"""The learned skill: what learning produces, the knowledge base stores and the tree executes."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from .conditions import Conflict, Repair
from .grounding import GroundedState, Grounder
from .primitives import Primitive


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
class Measurements:
    """The measured quantities behind the grounded states, at each boundary k = 0..K (what
    ``cobt explain`` quotes).

    ``ee_target`` (K+1,) metres, end effector to target object; ``target_goal`` (K+1,) metres,
    target to its goal position (its final pose relative to the goal object, placed on the goal
    object's pose at k); ``target_goal_start`` metres, the same at the first sample (``o=near``
    means at least the threshold closer than that); ``gripper`` (K+1,) closedness 0..1;
    ``gripper_events`` every gripper event as (seconds, "open" or "close"), seconds counted like
    ``Skill.times``.
    """

    ee_target: tuple[float, ...]
    target_goal: tuple[float, ...]
    target_goal_start: float
    gripper: tuple[float, ...]
    gripper_events: tuple[tuple[float, str], ...]

    def as_dict(self) -> dict[str, Any]:
        return {
            "ee_target_m": list(self.ee_target),
            "target_goal_m": list(self.target_goal),
            "target_goal_start_m": self.target_goal_start,
            "gripper": list(self.gripper),
            "gripper_events": [[t, v] for t, v in self.gripper_events],
        }

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> Measurements:
        return cls(
            tuple(float(x) for x in d["ee_target_m"]),
            tuple(float(x) for x in d["target_goal_m"]),
            float(d["target_goal_start_m"]),
            tuple(float(x) for x in d["gripper"]),
            tuple((float(t), str(v)) for t, v in d["gripper_events"]),
        )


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
        return cls(kind, str(d.get("name", "")),
                   tuple(cls.from_dict(c) for c in d.get("children", ())),
                   str(d.get("variable", "")), str(d.get("value", "")), int(d.get("action", 0)))


@dataclass(frozen=True)
class Skill:
    """A skill learned from one demonstration (the paper's memory entry, keyed by target object).

    ``boundaries`` sample indices of the demonstration, ``times`` their seconds, ``states`` the
    grounded state at each boundary; ``facts`` the ASP facts the conditions were derived from;
    ``measurements`` the distances behind the states (None for skills stored without them);
    ``repairs`` the repairs applied at learn time (empty: none); ``tree`` a stored tree structure
    that replaces the chained tree of the actions (None: the chain, design §6).
    """

    name: str
    target: str
    goal: str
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
    tree: TreeSpec | None = None

    @property
    def conflicted(self) -> bool:
        return bool(self.conflicts)


def _conflicts(records) -> tuple[Conflict, ...]:
    return tuple(
        Conflict(c["kind"], tuple(c["actions"]), tuple(c["variables"]), tuple(c["times"]),
                 c["message"])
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
