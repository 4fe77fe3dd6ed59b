"""Adaptation (design §9): each matched skill's goal re-expressed relative to its reference in the
goal scene, and the composite skill those adapted skills make.

- the grounder's goal offset becomes P_t in R's frame (P_t the target's scene pose, R the
  reference's scene pose), and its goal object becomes R;
- an action whose relative object was the memorised goal object G gets relative object R and
  T' = new_goal_offset ∘ old_goal_offset⁻¹ ∘ T: the end effector keeps its pose relative to
  where the target ends. Actions relative to the target (or to any other object) stay.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, cast

import py_trees

from ..geometry import Pose
from ..grounding import Roles
from ..skill import Skill

if TYPE_CHECKING:
    pass

from ..tree import build_composite_tree
from .plan import Step
from .scene import GoalScene

# --- adaptation: the maths of design §9 ------------------------------------------------------


@dataclass(frozen=True)
class AdaptedAction:
    """An action re-expressed relative to the new reference: its ``relative_object`` and
    ``goal_offset`` (the end-effector pose at the action's end in that object's frame)."""

    index: int
    relative_object: str
    goal_offset: Pose


def adapt(skill: Skill, reference: str, scene: GoalScene) -> tuple[Pose, tuple[AdaptedAction, ...]]:
    """The new goal offset of ``skill`` (its target's scene pose in ``reference``'s scene frame)
    and its actions that moved relative to its memorised goal object, re-expressed relative to
    ``reference`` with T' = new_goal_offset ∘ old_goal_offset⁻¹ ∘ T."""
    new_offset = scene.pose(skill.target).relative_to(scene.pose(reference).upright())
    carry = new_offset.compose(skill.grounder.goal_offset.inverse())
    actions = tuple(
        AdaptedAction(a.index, reference, carry.compose(a.primitive.goal_offset))
        for a in skill.actions
        if a.primitive.relative_object == skill.goal
    )
    return new_offset, actions


def adapted_skill(
    skill: Skill, reference: str, goal_offset: Pose, actions: Sequence[AdaptedAction]
) -> Skill:
    """``skill`` with its goal moved: goal object ``reference`` at ``goal_offset`` and the given
    actions' primitives re-targeted. Everything else (conditions, DMP weights) is unchanged."""
    by_index = {a.index: a for a in actions}
    new_actions = tuple(
        dataclasses.replace(
            a,
            primitive=dataclasses.replace(
                a.primitive,
                relative_object=by_index[a.index].relative_object,
                goal_offset=by_index[a.index].goal_offset,
            ),
        )
        if a.index in by_index
        else a
        for a in skill.actions
    )
    grounder = dataclasses.replace(
        skill.grounder, roles=Roles(skill.target, reference), goal_offset=goal_offset
    )
    return dataclasses.replace(skill, grounder=grounder, actions=new_actions)


# --- the composite skill ----------------------------------------------------------------------


@dataclass(frozen=True)
class Component:
    """One skill of a composite: the logic's ``step``, the adapted ``goal_offset`` and
    ``actions``, and ``skill_version`` (the knowledge-base version it was adapted from; "" for a
    skill that was not stored)."""

    step: Step
    goal_offset: Pose
    actions: tuple[AdaptedAction, ...]
    skill_version: str = ""


@dataclass(frozen=True)
class Composite:
    """A composite skill: ``components`` in execution order, composed from ``scene``;
    ``skills`` the adapted skills the tree runs (not stored: rebuilt from the components);
    ``facts`` the composition's ASP input."""

    name: str
    scene: GoalScene
    components: tuple[Component, ...]
    alternatives: tuple[tuple[str, str], ...]
    facts: str
    collision_distance_m: float
    created: str = ""
    skills: tuple[Skill, ...] = field(default=(), compare=False)
    timing_s: dict[str, float] = field(default_factory=dict, compare=False)

    def tree(self) -> py_trees.behaviour.Behaviour:
        """The composite tree of the adapted skills (its structure; see :func:`cobt.tree.connect`)."""
        return build_composite_tree(self.name, self.skills)


def components_table(c: Composite) -> str:
    rows = [("#", "skill", "places", "relative to", "because", "after")]
    for k in c.components:
        s = k.step
        why = (
            "memorised goal"
            if s.reference_why == "memorised_goal"
            # a nearest reference has its distance (Step.reference_distance_m is not None)
            else f"nearest ({cast(float, s.reference_distance_m) * 1000:.0f} mm)"
        )
        rows.append(
            (
                str(s.position),
                s.skill,
                s.target,
                s.reference,
                why,
                ", ".join(sorted({d.skill for d in s.after})) or "—",
            )
        )
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def renamed(skill: Skill, name: str, names: Mapping[str, str]) -> Skill:
    """``skill`` stored as ``name`` with its objects renamed by ``names`` (old -> new): the same
    demonstration taught about other objects (the composition benchmark's knowledge base)."""

    def n(o: str) -> str:
        return names.get(o, o)

    actions = tuple(
        dataclasses.replace(
            a,
            primitive=dataclasses.replace(
                a.primitive, relative_object=n(a.primitive.relative_object)
            ),
        )
        for a in skill.actions
    )
    grounder = dataclasses.replace(skill.grounder, roles=Roles(n(skill.target), n(skill.goal)))
    return dataclasses.replace(
        skill,
        name=name,
        objects=tuple(n(o) for o in skill.objects),
        grounder=grounder,
        actions=actions,
    )
