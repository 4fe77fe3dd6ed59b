"""The plan (design §9): what the logic (``logic/composition.lp``) decides for a goal scene — which
skill places each object, relative to which reference, in which order, and the conflicts — and why.

This module computes the distances the logic compares (integer millimetres) and reads its atoms
back; it decides nothing itself.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from .. import asp
from ..errors import CobtError
from ..records import JsonRecord
from ..skill import Skill

if TYPE_CHECKING:
    from .adapt import Composite

from .scene import GoalScene

COLLISION_DISTANCE_M = 0.03  # two goals closer than this collide (a 4 cm cube's half diagonal)


class CompositionError(CobtError):
    """A goal scene cannot be composed from the knowledge base; ``conflicts`` says why."""

    def __init__(self, message: str, conflicts: Sequence[CompositionConflict] = ()):
        super().__init__(message)
        self.conflicts = tuple(conflicts)


# --- what the logic sees of a skill -----------------------------------------------------------


@dataclass(frozen=True)
class SkillSummary:
    """What composition needs of a stored skill before loading it: its ``target``, memorised
    ``goal``, demonstration ``objects`` and each action's relative object, (index, name)."""

    name: str
    target: str
    goal: str
    objects: tuple[str, ...]
    relative_objects: tuple[tuple[int, str], ...]

    @classmethod
    def of(cls, skill: Skill) -> SkillSummary:
        return cls(
            skill.name,
            skill.target,
            skill.goal,
            tuple(skill.objects),
            tuple((a.index, a.primitive.relative_object) for a in skill.actions),
        )

    @classmethod
    def from_record(cls, meta: Mapping[str, Any]) -> SkillSummary:
        """From a skill's ``skill.json`` (:meth:`KnowledgeBase.record`)."""
        return cls(
            str(meta["skill"]),
            str(meta["target"]),
            str(meta["goal"]),
            tuple(str(o) for o in meta["objects"]),
            tuple(
                (int(a["index"]), str(a["primitive"]["relative_object"])) for a in meta["actions"]
            ),
        )


def composition_facts(
    scene: GoalScene,
    skills: Iterable[SkillSummary],
    collision_distance_m: float = COLLISION_DISTANCE_M,
) -> tuple[asp.Predicate, ...]:
    """The input facts of ``logic/composition.lp``: every skill in the knowledge-base vocabulary,
    the scene's objects in order, their roles and their pairwise distances (integer mm)."""
    facts: list[asp.Predicate] = [asp.CollisionDistance(mm=_mm(collision_distance_m))]
    for s in skills:
        facts += [
            asp.KbSkill(s=s.name),
            asp.KbTarget(s=s.name, o=s.target),
            asp.KbGoal(s=s.name, o=s.goal),
        ]
        facts += [asp.KbObject(s=s.name, o=o) for o in s.objects]
        facts += [asp.KbRelativeObject(s=s.name, a=a, o=o) for a, o in s.relative_objects]
    positions = np.array([o.pose.position for o in scene.objects])
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    names = scene.object_names
    for i, o in enumerate(scene.objects):
        facts.append(asp.SceneObject(o=o.name, i=i + 1))
        if o.role is not None:
            facts.append(asp.SceneRole(o=o.name, role=o.role))
        facts += [
            asp.SceneDistance(o1=o.name, o2=names[j], mm=_mm(gaps[i, j]))
            for j in range(len(names))
            if j != i
        ]
    return tuple(facts)


def _mm(metres: float) -> int:
    return int(round(float(metres) * 1000.0))


# --- the plan: what the logic decided ---------------------------------------------------------


@dataclass(frozen=True)
class Dependency:
    """Skill ``skill`` must run first because ``why``: "reference_is_target" (it places
    ``obj``, the reference of the later skill's goal) or "goal_is_reference" (``obj`` is its
    memorised goal object and the reference the later skill borrowed from the scene)."""

    skill: str
    why: str
    obj: str


@dataclass(frozen=True)
class Step:
    """One matched skill, in execution order: it places ``target`` relative to ``reference``,
    chosen because ``reference_why`` ("memorised_goal", or "nearest" at
    ``reference_distance_m`` from the target's scene position); ``depth`` the longest chain of
    skills that run before it, ``after`` the skills it directly waits for."""

    position: int
    skill: str
    target: str
    memorised_goal: str
    reference: str
    reference_why: str
    reference_distance_m: float | None
    depth: int
    after: tuple[Dependency, ...]


@dataclass(frozen=True)
class CompositionConflict(JsonRecord):
    """Why a goal scene cannot be composed: ``kind`` (unknown_object, no_skill, collision,
    circular, no_reference, missing_object, nothing_placed), the objects and skills involved."""

    kind: str
    objects: tuple[str, ...]
    skills: tuple[str, ...]
    message: str


@dataclass(frozen=True)
class Plan:
    """The logic's answer for a goal scene: ``steps`` in execution order, ``alternatives``
    (skill, object) pairs of skills that carry an object but were not chosen, ``conflicts``,
    ``facts`` the ASP input as text (stored with a composite for ``cobt explain``)."""

    scene: GoalScene
    steps: tuple[Step, ...]
    alternatives: tuple[tuple[str, str], ...]
    conflicts: tuple[CompositionConflict, ...]
    facts: str
    collision_distance_m: float
    timing_s: dict[str, float] = field(default_factory=dict, compare=False)


def plan(
    scene: GoalScene,
    skills: Iterable[SkillSummary | Skill],
    collision_distance_m: float = COLLISION_DISTANCE_M,
) -> Plan:
    """Match ``scene`` against ``skills``, choose references, order, and find conflicts."""
    t0 = time.perf_counter()
    summaries = [s if isinstance(s, SkillSummary) else SkillSummary.of(s) for s in skills]
    facts = composition_facts(scene, summaries, collision_distance_m)
    t1 = time.perf_counter()
    atoms = asp.solve_composition(facts)
    t2 = time.perf_counter()
    result = plan_from_atoms(
        scene, atoms, summaries, asp.composition_text(facts), collision_distance_m
    )
    t3 = time.perf_counter()
    return dataclasses.replace(
        result,
        timing_s={
            "facts": round(t1 - t0, 5),
            "logic": round(t2 - t1, 5),
            "plan": round(t3 - t2, 5),
        },
    )


def plan_from_atoms(
    scene: GoalScene,
    atoms: asp.CompositionAtoms,
    skills: Iterable[SkillSummary],
    facts: str,
    collision_distance_m: float,
) -> Plan:
    """Read the logic's atoms back as a :class:`Plan` (``skills``: at least the matched ones)."""
    by_name = {s.name: s for s in skills}
    targets = {m.s: m.o for m in atoms.matches}
    references = {r.s: r for r in atoms.references}
    depths = {d.s: d.d for d in atoms.depths}
    after: dict[str, list[Dependency]] = {}
    for b in atoms.before:
        after.setdefault(b.b, []).append(Dependency(b.a, b.why.meta.name, b.why.r))
    steps = []
    for p in atoms.positions:
        if p.s not in references:  # no_reference: reported below, there is no step to take
            continue
        ref = references[p.s]
        nearest = isinstance(ref.why, asp.WhyNearest)
        steps.append(
            Step(
                position=p.p,
                skill=p.s,
                target=targets[p.s],
                memorised_goal=by_name[p.s].goal,
                reference=ref.r,
                reference_why="nearest" if nearest else "memorised_goal",
                reference_distance_m=ref.why.mm / 1000.0
                if isinstance(ref.why, asp.WhyNearest)
                else None,
                depth=depths[p.s],
                after=tuple(after.get(p.s, ())),
            )
        )
    conflicts = _conflicts(scene, atoms, by_name, targets, collision_distance_m)
    alternatives = tuple((a.s, a.o) for a in atoms.alternatives)
    return Plan(scene, tuple(steps), alternatives, conflicts, facts, collision_distance_m)


_WHY_TEXT = {
    "reference_is_target": "its goal is relative to {obj}, which {skill} places",
    "goal_is_reference": "its goal is expressed in {obj}, borrowed from the scene, and {obj} is "
    "the memorised goal object of {skill}",
}


def _conflicts(
    scene, atoms, skills, targets, collision_distance_m
) -> tuple[CompositionConflict, ...]:
    out = []
    for u in atoms.unknown_objects:
        out.append(
            CompositionConflict(
                "unknown_object",
                (u.o,),
                (),
                f"scene object {u.o!r} is in no skill's demonstration: no skill carries it or was "
                'shown it; mark it "role": "reference" if it is only a frame for other goals, or '
                "teach a skill that carries it",
            )
        )
    carried = sorted({s.target for s in skills.values()})
    for n in atoms.no_skill:
        listing = ", ".join(carried[:12]) + (", …" if len(carried) > 12 else "") or "nothing"
        out.append(
            CompositionConflict(
                "no_skill",
                (n.o,),
                (),
                f'scene object {n.o!r} is marked "role": "place", but no skill in the knowledge '
                f"base carries it (the skills carry: {listing})",
            )
        )
    by_target = {o: s for s, o in targets.items()}
    for c in atoms.collisions:
        out.append(
            CompositionConflict(
                "collision",
                (c.o1, c.o2),
                (by_target.get(c.o1, ""), by_target.get(c.o2, "")),
                f"the goals of {c.o1!r} and {c.o2!r} collide: the scene puts them {c.mm} mm apart, "
                f"closer than {_mm(collision_distance_m)} mm",
            )
        )
    for c in atoms.circular:
        links = [
            f"{b.a} before {b.b} ({_WHY_TEXT[b.why.meta.name].format(obj=b.why.r, skill=b.a)})"
            for b in atoms.before
            if {b.a, b.b} <= {c.a, c.b}
        ]
        detail = "; ".join(links) or "through other skills"
        out.append(
            CompositionConflict(
                "circular",
                tuple(sorted({targets.get(c.a, ""), targets.get(c.b, "")})),
                (c.a, c.b),
                f"skills {c.a!r} and {c.b!r} must each run before the other: {detail}",
            )
        )
    for n in atoms.no_reference:
        goal = skills[n.s].goal if n.s in skills else "?"
        out.append(
            CompositionConflict(
                "no_reference",
                (targets[n.s],),
                (n.s,),
                f"skill {n.s!r} places {targets[n.s]!r}, but its memorised goal object {goal!r} is not "
                "in the scene and every other scene object was in its demonstration: there is no object "
                "to express the goal in",
            )
        )
    for m in atoms.missing_objects:
        out.append(
            CompositionConflict(
                "missing_object",
                (m.o,),
                (m.s,),
                f"action {m.a} of skill {m.s!r} moves relative to {m.o!r}, which the goal scene lacks; "
                f"the scene has {', '.join(scene.object_names)}",
            )
        )
    if atoms.nothing_placed:
        out.append(
            CompositionConflict(
                "nothing_placed",
                scene.object_names,
                (),
                f"the goal scene places nothing: none of its objects ({', '.join(scene.object_names)}) is "
                "the target of a skill in the knowledge base"
                + (f" (the skills carry: {', '.join(carried[:12])})" if carried else ""),
            )
        )
    return tuple(out)


# --- explanations -----------------------------------------------------------------------------


def explain(composite: Composite) -> dict[str, Any]:
    """Why this order and why each reference, from the logic: the stored facts are solved again
    and the atoms quoted (``atoms``) beside their reading in words (``text``)."""
    atoms = asp.solve_composition(texts=[composite.facts])
    goals = {k.step.skill: k.step.memorised_goal for k in composite.components}
    summaries = [SkillSummary(s, "", g, (), ()) for s, g in goals.items()]
    result = plan_from_atoms(
        composite.scene, atoms, summaries, composite.facts, composite.collision_distance_m
    )
    steps = []
    for i, step in enumerate(result.steps):
        previous = result.steps[i - 1] if i > 0 else None
        steps.append(
            {
                "position": step.position,
                "skill": step.skill,
                "target": step.target,
                "reference": step.reference,
                "why_reference": _reference_text(step),
                "why_order": _order_text(step, previous, composite.scene),
                "atoms": [
                    str(a.raw)
                    for a in (
                        *atoms.matches,
                        *atoms.references,
                        *atoms.before,
                        *atoms.depths,
                        *atoms.positions,
                    )
                    if step.skill in (getattr(a, "s", None), getattr(a, "b", None))
                ],
            }
        )
    alternatives = [
        f"{s} also carries {o}, but {next(k.step.skill for k in composite.components if k.step.target == o)} "
        "was preferred (a skill whose memorised goal object is in the scene first, then by name)"
        for s, o in result.alternatives
    ]
    return {"composite": composite.name, "steps": steps, "alternatives": alternatives}


def _reference_text(step: Step) -> str:
    if step.reference_why == "memorised_goal":
        return (
            f"{step.reference} is the memorised goal object of {step.skill} (where {step.target} "
            "ended in its demonstration) and it is in the goal scene"
        )
    assert step.reference_distance_m is not None  # a nearest reference has its distance
    return (
        f"the memorised goal object {step.memorised_goal} is not in the goal scene; "
        f"{step.reference} is the nearest scene object its demonstration did not involve, "
        f"{step.reference_distance_m * 1000:.0f} mm from {step.target}'s place"
    )


def _order_text(step: Step, previous: Step | None, scene: GoalScene) -> str:
    waits = [
        f"runs after {d.skill}: " + _WHY_TEXT[d.why].format(obj=d.obj, skill=d.skill)
        for d in step.after
    ]
    if previous is None:
        return "; ".join(waits) or "runs first: no skill has to run before it"
    if previous.skill not in {d.skill for d in step.after} and previous.depth == step.depth:
        listed = (
            f"no dependency orders it against {previous.skill}; the goal scene lists "
            f"{previous.target} before {step.target}"
        )
        waits.append(listed)
    elif not waits:
        waits.append(f"no skill has to run before it; it follows {previous.skill}")
    return "; ".join(waits)


def explanation_text(e: Mapping[str, Any]) -> str:
    lines = [f"composite {e['composite']}: {len(e['steps'])} skill(s), in this order"]
    for s in e["steps"]:
        lines.append(
            f"{s['position']}. {s['skill']} places {s['target']} relative to {s['reference']}"
        )
        lines.append(f"   reference: {s['why_reference']}")
        lines.append(f"   order: {s['why_order']}")
        lines.append(f"   atoms: {' '.join(a + '.' for a in s['atoms'])}")
    lines += [f"note: {a}" for a in e["alternatives"]]
    return "\n".join(lines)
