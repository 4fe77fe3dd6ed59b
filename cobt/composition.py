"""Composition (design §9): a goal scene matched against the knowledge base, each matched skill's
goal adapted to the scene, the adapted skills ordered into one composite skill.

::

    goal scene ─► facts ─► logic/composition.lp ─► matches, references, order, conflicts
                                                      └─► adapted skills ─► composite (KB) ─► tree

A goal scene lists object poses in the robot base frame. Every scene object that some skill
carries (its target) is matched to a skill. Its new goal is the object's scene pose expressed in
the frame of a *reference* object: the skill's memorised goal object when that is in the scene,
else the nearest scene object its demonstration did not involve (possibly one another skill
moves: that skill then runs first). The logic decides matches, references, order
and conflicts; this module computes the distances the logic compares (integer millimetres) and
the adapted transforms:

- the grounder's goal offset becomes P_t in R's frame (P_t the target's scene pose, R the
  reference's scene pose), and its goal object becomes R;
- an action whose relative object was the memorised goal object G gets relative object R and
  T' = new_goal_offset ∘ old_goal_offset⁻¹ ∘ T: the end effector keeps its pose relative to
  where the target ends. Actions relative to the target (or to any other object) stay.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from . import asp
from .demonstration import QUATERNION_TOLERANCE
from .errors import CobtError, KnowledgeBaseError
from .geometry import Pose
from .grounding import Roles
from .skill import Skill

if TYPE_CHECKING:
    from .knowledge_base import KnowledgeBase

SCENE_FORMAT = "cobt-scene"
SCENE_VERSION = 1
ROLES = ("place", "reference")
OBJECT_NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")
COLLISION_DISTANCE_M = 0.03  # two goals closer than this collide (a 4 cm cube's half diagonal)
COMPOSITE_FORMAT = "cobt-composite"  # composite.json, written by cobt.knowledge_base
COMPOSITE_VERSION = 1


class SceneError(CobtError):
    """A goal scene file is malformed: names the file, the object, the field and what is valid."""


class CompositionError(CobtError):
    """A goal scene cannot be composed from the knowledge base; ``conflicts`` says why."""

    def __init__(self, message: str, conflicts: Sequence[CompositionConflict] = ()):
        super().__init__(message)
        self.conflicts = tuple(conflicts)


# --- the goal scene --------------------------------------------------------------------------


@dataclass(frozen=True)
class SceneObject:
    """One object of a goal scene: ``pose`` in the robot base frame (metres, unit wxyz);
    ``role`` "place" (a skill must place it), "reference" (it stays where it is, a frame for
    other goals) or None (placed when some skill carries it)."""

    name: str
    pose: Pose
    role: str | None = None


@dataclass(frozen=True)
class GoalScene:
    """Object names and poses the composite is to reach, in the order the scene lists them."""

    objects: tuple[SceneObject, ...]
    source: str = ""

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(o.name for o in self.objects)

    def object(self, name: str) -> SceneObject:
        for o in self.objects:
            if o.name == name:
                return o
        raise SceneError(f"{self.source}: no object {name!r}; the scene has {', '.join(self.names)}")

    def pose(self, name: str) -> Pose:
        return self.object(name).pose


def scene_from_dict(data: Any, source: str = "goal scene") -> GoalScene:
    """Validate a parsed ``cobt-scene`` document (see :func:`scene_to_dict`).

    Raises:
        SceneError: wrong format or version, no objects, a bad name, a position or quaternion
            that is not 3 (4) finite numbers, a non-unit quaternion, an unknown role or key.
    """
    example = '{"format": "cobt-scene", "version": 1, "objects": {"cube": {"position": [x, y, z], "quaternion": [w, x, y, z]}}}'
    if not isinstance(data, dict):
        raise SceneError(f"{source}: a goal scene is a JSON object like {example}, not {_kind(data)}")
    unknown = sorted(set(data) - {"format", "version", "objects", "description"})
    if unknown:
        raise SceneError(f"{source}: unknown key(s) {', '.join(map(repr, unknown))}; "
                         "valid keys: format, version, objects, description")
    if data.get("format") != SCENE_FORMAT:
        raise SceneError(f"{source}: \"format\" is {data.get('format')!r}; a goal scene has "
                         f"\"format\": \"{SCENE_FORMAT}\"")
    version = data.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise SceneError(f"{source}: \"version\" is {version!r}; this CoBT reads goal scene "
                         f"version {SCENE_VERSION} (an integer)")
    if version > SCENE_VERSION:
        raise SceneError(f"{source}: goal scene version {version} was written by a newer CoBT; "
                         f"this one reads version {SCENE_VERSION}: upgrade CoBT")
    objects = data.get("objects")
    if not isinstance(objects, dict) or not objects:
        raise SceneError(f"{source}: \"objects\" must be a non-empty JSON object mapping names to "
                         f"poses, got {_kind(objects)}")
    parsed = []
    for name, entry in objects.items():
        if not OBJECT_NAME_RE.match(name):
            raise SceneError(f"{source}: object name {name!r} is not valid: use 1–64 letters, "
                             "digits, '_' or '-', starting with a letter")
        where = f"{source}: object {name!r}"
        if not isinstance(entry, dict):
            raise SceneError(f"{where}: expected {{\"position\": [x, y, z], \"quaternion\": "
                             f"[w, x, y, z]}}, got {_kind(entry)}")
        extra = sorted(set(entry) - {"position", "quaternion", "role"})
        if extra:
            raise SceneError(f"{where}: unknown key(s) {', '.join(map(repr, extra))}; valid keys: "
                             "position, quaternion, role")
        for key in ("position", "quaternion"):
            if key not in entry:
                raise SceneError(f"{where}: \"{key}\" is missing")
        position = _numbers(entry["position"], 3, f"{where}: \"position\" (metres, x y z)")
        quaternion = _numbers(entry["quaternion"], 4, f"{where}: \"quaternion\" (w, x, y, z)")
        norm = float(np.linalg.norm(quaternion))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise SceneError(f"{where}: \"quaternion\" {list(quaternion)} has norm {norm:.4f}; a "
                             f"unit quaternion (norm 1 ± {QUATERNION_TOLERANCE}, scalar first) is "
                             "required")
        role = entry.get("role")
        if role is not None and role not in ROLES:
            raise SceneError(f"{where}: \"role\" is {role!r}; valid roles: place, reference")
        parsed.append(SceneObject(name, Pose.of(position, quaternion), role))
    return GoalScene(tuple(parsed), source)


def scene_to_dict(scene: GoalScene) -> dict[str, Any]:
    """The ``cobt-scene`` document of a goal scene: positions in metres and quaternions (w, x,
    y, z) in the robot base frame, rounded to 1e-6."""
    objects: dict[str, Any] = {}
    for o in scene.objects:
        entry: dict[str, Any] = {
            "position": [round(float(v), 6) for v in o.pose.position],
            "quaternion": [round(float(v), 6) for v in o.pose.quaternion],
        }
        if o.role is not None:
            entry["role"] = o.role
        objects[o.name] = entry
    return {"format": SCENE_FORMAT, "version": SCENE_VERSION, "objects": objects}


def load_scene(path: str | Path) -> GoalScene:
    """Read and validate a goal scene JSON file. Raises SceneError."""
    path = Path(path)
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise SceneError(f"cannot read goal scene {path}: {exc.strerror or exc}") from None
    try:
        data = json.loads(text, object_pairs_hook=_no_duplicates(str(path)))
    except json.JSONDecodeError as exc:
        raise SceneError(f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column "
                         f"{exc.colno}") from None
    return scene_from_dict(data, str(path))


def save_scene(scene: GoalScene, path: str | Path) -> Path:
    path = Path(path)
    if path.parent and not path.parent.exists():
        path.parent.mkdir(parents=True)
    path.write_text(json.dumps(scene_to_dict(scene), indent=2) + "\n", encoding="utf-8")
    return path


def _no_duplicates(source: str) -> Callable[[list[tuple[str, Any]]], dict]:
    def hook(pairs: list[tuple[str, Any]]) -> dict:
        seen: dict[str, Any] = {}
        for key, value in pairs:
            if key in seen:
                raise SceneError(f"{source}: key {key!r} appears twice in one JSON object")
            seen[key] = value
        return seen

    return hook


def _numbers(value: Any, n: int, what: str) -> np.ndarray:
    if not isinstance(value, list) or len(value) != n:
        raise SceneError(f"{what} must be a list of {n} numbers, got {_kind(value)}")
    for i, v in enumerate(value):
        if isinstance(v, bool) or not isinstance(v, (int, float)):
            raise SceneError(f"{what}: element {i} is {v!r}, not a number")
        if not math.isfinite(v):
            raise SceneError(f"{what}: element {i} is {v}, not a finite number")
    return np.asarray(value, float)


def _kind(value: Any) -> str:
    if isinstance(value, (list, dict)):
        return f"{type(value).__name__} {json.dumps(value)[:60]}"
    return f"{type(value).__name__} {value!r}"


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
        return cls(skill.name, skill.target, skill.goal, tuple(skill.objects),
                   tuple((a.index, a.primitive.relative_object) for a in skill.actions))

    @classmethod
    def from_record(cls, meta: Mapping[str, Any]) -> SkillSummary:
        """From a skill's ``skill.json`` (:meth:`KnowledgeBase.record`)."""
        return cls(str(meta["skill"]), str(meta["target"]), str(meta["goal"]),
                   tuple(str(o) for o in meta["objects"]),
                   tuple((int(a["index"]), str(a["primitive"]["relative_object"]))
                         for a in meta["actions"]))


def composition_facts(scene: GoalScene, skills: Iterable[SkillSummary],
                      collision_distance_m: float = COLLISION_DISTANCE_M) -> tuple[asp.Predicate, ...]:
    """The input facts of ``logic/composition.lp``: every skill in the knowledge-base vocabulary,
    the scene's objects in order, their roles and their pairwise distances (integer mm)."""
    facts: list[asp.Predicate] = [asp.CollisionDistance(mm=_mm(collision_distance_m))]
    for s in skills:
        facts += [asp.KbSkill(s=s.name), asp.KbTarget(s=s.name, o=s.target),
                  asp.KbGoal(s=s.name, o=s.goal)]
        facts += [asp.KbObject(s=s.name, o=o) for o in s.objects]
        facts += [asp.KbRelativeObject(s=s.name, a=a, o=o) for a, o in s.relative_objects]
    positions = np.array([o.pose.position for o in scene.objects])
    gaps = np.linalg.norm(positions[:, None] - positions[None], axis=-1)
    names = scene.names
    for i, o in enumerate(scene.objects):
        facts.append(asp.SceneObject(o=o.name, i=i + 1))
        if o.role is not None:
            facts.append(asp.SceneRole(o=o.name, role=o.role))
        facts += [asp.SceneDistance(o1=o.name, o2=names[j], mm=_mm(gaps[i, j]))
                  for j in range(len(names)) if j != i]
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
class CompositionConflict:
    """Why a goal scene cannot be composed: ``kind`` (unknown_object, no_skill, collision,
    circular, no_reference, missing_object, nothing_placed), the objects and skills involved."""

    kind: str
    objects: tuple[str, ...]
    skills: tuple[str, ...]
    message: str

    def as_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "objects": list(self.objects), "skills": list(self.skills),
                "message": self.message}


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


def plan(scene: GoalScene, skills: Iterable[SkillSummary | Skill],
         collision_distance_m: float = COLLISION_DISTANCE_M) -> Plan:
    """Match ``scene`` against ``skills``, choose references, order, and find conflicts."""
    t0 = time.perf_counter()
    summaries = [s if isinstance(s, SkillSummary) else SkillSummary.of(s) for s in skills]
    facts = composition_facts(scene, summaries, collision_distance_m)
    t1 = time.perf_counter()
    atoms = asp.solve_composition(facts)
    t2 = time.perf_counter()
    result = plan_from_atoms(scene, atoms, summaries, asp.composition_text(facts),
                             collision_distance_m)
    t3 = time.perf_counter()
    return dataclasses.replace(result, timing_s={"facts": round(t1 - t0, 5),
                                                 "logic": round(t2 - t1, 5),
                                                 "plan": round(t3 - t2, 5)})


def plan_from_atoms(scene: GoalScene, atoms: asp.CompositionAtoms, skills: Iterable[SkillSummary],
                    facts: str, collision_distance_m: float) -> Plan:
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
        steps.append(Step(
            position=p.p, skill=p.s, target=targets[p.s], memorised_goal=by_name[p.s].goal,
            reference=ref.r, reference_why="nearest" if nearest else "memorised_goal",
            reference_distance_m=ref.why.mm / 1000.0 if nearest else None,
            depth=depths[p.s], after=tuple(after.get(p.s, ())),
        ))
    conflicts = _conflicts(scene, atoms, by_name, targets, collision_distance_m)
    alternatives = tuple((a.s, a.o) for a in atoms.alternatives)
    return Plan(scene, tuple(steps), alternatives, conflicts, facts, collision_distance_m)


_WHY_TEXT = {
    "reference_is_target": "its goal is relative to {obj}, which {skill} places",
    "goal_is_reference": "its goal is expressed in {obj}, borrowed from the scene, and {obj} is "
                         "the memorised goal object of {skill}",
}


def _conflicts(scene, atoms, skills, targets, collision_distance_m) -> tuple[CompositionConflict, ...]:
    out = []
    for u in atoms.unknown_objects:
        out.append(CompositionConflict(
            "unknown_object", (u.o,), (),
            f"scene object {u.o!r} is in no skill's demonstration: no skill carries it or was "
            "shown it; mark it \"role\": \"reference\" if it is only a frame for other goals, or "
            "teach a skill that carries it"))
    carried = sorted({s.target for s in skills.values()})
    for n in atoms.no_skill:
        listing = ", ".join(carried[:12]) + (", …" if len(carried) > 12 else "") or "nothing"
        out.append(CompositionConflict(
            "no_skill", (n.o,), (),
            f"scene object {n.o!r} is marked \"role\": \"place\", but no skill in the knowledge "
            f"base carries it (the skills carry: {listing})"))
    by_target = {o: s for s, o in targets.items()}
    for c in atoms.collisions:
        out.append(CompositionConflict(
            "collision", (c.o1, c.o2), (by_target.get(c.o1, ""), by_target.get(c.o2, "")),
            f"the goals of {c.o1!r} and {c.o2!r} collide: the scene puts them {c.mm} mm apart, "
            f"closer than {_mm(collision_distance_m)} mm"))
    for c in atoms.circular:
        links = [f"{b.a} before {b.b} ({_WHY_TEXT[b.why.meta.name].format(obj=b.why.r, skill=b.a)})"
                 for b in atoms.before if {b.a, b.b} <= {c.a, c.b}]
        detail = "; ".join(links) or "through other skills"
        out.append(CompositionConflict(
            "circular", tuple(sorted({targets.get(c.a, ""), targets.get(c.b, "")})), (c.a, c.b),
            f"skills {c.a!r} and {c.b!r} must each run before the other: {detail}"))
    for n in atoms.no_reference:
        goal = skills[n.s].goal if n.s in skills else "?"
        out.append(CompositionConflict(
            "no_reference", (targets[n.s],), (n.s,),
            f"skill {n.s!r} places {targets[n.s]!r}, but its memorised goal object {goal!r} is not "
            "in the scene and every other scene object was in its demonstration: there is no object "
            "to express the goal in"))
    for m in atoms.missing_objects:
        out.append(CompositionConflict(
            "missing_object", (m.o,), (m.s,),
            f"action {m.a} of skill {m.s!r} moves relative to {m.o!r}, which the goal scene lacks; "
            f"the scene has {', '.join(scene.names)}"))
    if atoms.nothing_placed:
        out.append(CompositionConflict(
            "nothing_placed", scene.names, (),
            f"the goal scene places nothing: none of its objects ({', '.join(scene.names)}) is "
            "the target of a skill in the knowledge base"
            + (f" (the skills carry: {', '.join(carried[:12])})" if carried else "")))
    return tuple(out)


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
    new_offset = scene.pose(skill.target).relative_to(scene.pose(reference))
    carry = new_offset.compose(skill.grounder.goal_offset.inverse())
    actions = tuple(
        AdaptedAction(a.index, reference, carry.compose(a.primitive.goal_offset))
        for a in skill.actions
        if a.primitive.relative_object == skill.goal
    )
    return new_offset, actions


def adapted_skill(skill: Skill, reference: str, goal_offset: Pose,
                  actions: Sequence[AdaptedAction]) -> Skill:
    """``skill`` with its goal moved: goal object ``reference`` at ``goal_offset`` and the given
    actions' primitives re-targeted. Everything else (conditions, DMP weights) is unchanged."""
    by_index = {a.index: a for a in actions}
    new_actions = tuple(
        dataclasses.replace(a, primitive=dataclasses.replace(
            a.primitive, relative_object=by_index[a.index].relative_object,
            goal_offset=by_index[a.index].goal_offset))
        if a.index in by_index else a
        for a in skill.actions
    )
    grounder = dataclasses.replace(skill.grounder, roles=Roles(skill.target, reference),
                                   goal_offset=goal_offset)
    return dataclasses.replace(skill, goal=reference, grounder=grounder, actions=new_actions)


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

    def tree(self, world=None, memory=None):
        from .composite import build_composite_tree

        return build_composite_tree(self.name, self.skills, world, memory)


def compose(scene: GoalScene, name: str, skills: Sequence[Skill],
            collision_distance_m: float = COLLISION_DISTANCE_M,
            versions: Mapping[str, str] | None = None) -> Composite:
    """Compose ``scene`` from in-memory ``skills``. Raises CompositionError on any conflict."""
    by_name = {s.name: s for s in skills}
    return _compose(scene, name, [SkillSummary.of(s) for s in skills], by_name.__getitem__,
                    collision_distance_m, versions or {})


def compose_from_kb(scene: GoalScene, name: str, kb: KnowledgeBase,
                    collision_distance_m: float = COLLISION_DISTANCE_M) -> Composite:
    """Compose ``scene`` from every skill in ``kb``: the matched skills alone are loaded in full.
    Raises CompositionError on any conflict (nothing is stored here)."""
    from .knowledge_base import check_name

    check_name(name)
    if name in kb:
        raise KnowledgeBaseError(f"{name!r} is a skill in {kb.root}; choose another name for the "
                                 "composite")
    t0 = time.perf_counter()
    names = kb.names()
    if not names:
        raise CompositionError(f"the knowledge base {kb.root} has no skills to compose from")
    summaries = [SkillSummary.from_record(kb.record(n)) for n in names]
    read = time.perf_counter() - t0
    composite = _compose(scene, name, summaries, kb.load, collision_distance_m,
                         {n: kb.version(n) for n in names})
    composite.timing_s["read"] = round(read, 5)
    composite.timing_s["total"] = round(time.perf_counter() - t0, 5)
    return composite


def _compose(scene, name, summaries, load, collision_distance_m, versions) -> Composite:
    result = plan(scene, summaries, collision_distance_m)
    if result.conflicts:
        kinds = ", ".join(sorted({c.kind for c in result.conflicts}))
        lines = "\n".join(f"  [{c.kind}] {c.message}" for c in result.conflicts)
        raise CompositionError(
            f"{scene.source or 'the goal scene'} cannot be composed ({kinds}); nothing stored:\n{lines}",
            result.conflicts)
    t0 = time.perf_counter()
    components, adapted = [], []
    for step in result.steps:
        skill = load(step.skill)
        offset, actions = adapt(skill, step.reference, scene)
        components.append(Component(step, offset, actions, versions.get(step.skill, "")))
        adapted.append(adapted_skill(skill, step.reference, offset, actions))
    timing = dict(result.timing_s, adapt=round(time.perf_counter() - t0, 5))
    return Composite(name, scene, tuple(components), result.alternatives, result.facts,
                     collision_distance_m,
                     created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
                     skills=tuple(adapted), timing_s=timing)


def composite_to_record(c: Composite) -> dict[str, Any]:
    """The ``composite.json`` record: the scene, and per component the skill (name, version),
    its reference and why, the adapted goal offset and action offsets (x, y, z, qw, qx, qy, qz)."""
    return {
        "format": COMPOSITE_FORMAT,
        "version": COMPOSITE_VERSION,
        "composite": c.name,
        "created": c.created,
        "collision_distance_m": c.collision_distance_m,
        "scene": scene_to_dict(c.scene),
        "scene_source": c.scene.source,
        "components": [
            {
                "position": k.step.position,
                "skill": k.step.skill,
                "skill_version": k.skill_version,
                "target": k.step.target,
                "memorised_goal": k.step.memorised_goal,
                "reference": k.step.reference,
                "reference_why": k.step.reference_why,
                "reference_distance_m": k.step.reference_distance_m,
                "depth": k.step.depth,
                "after": [{"skill": d.skill, "why": d.why, "object": d.obj} for d in k.step.after],
                "goal_offset": _array(k.goal_offset),
                "actions": [{"index": a.index, "relative_object": a.relative_object,
                             "goal_offset": _array(a.goal_offset)} for a in k.actions],
            }
            for k in c.components
        ],
        "alternatives": [{"skill": s, "object": o} for s, o in c.alternatives],
    }


def _array(p: Pose) -> list[float]:
    return [float(v) for v in p.as_array()]


def composite_from_record(record: Mapping[str, Any], facts: str) -> Composite:
    """The composite of a ``composite.json`` record, without its adapted skills."""
    scene = scene_from_dict(record["scene"], str(record.get("scene_source", "")) or "stored scene")
    components = []
    for k in record["components"]:
        step = Step(int(k["position"]), str(k["skill"]), str(k["target"]), str(k["memorised_goal"]),
                    str(k["reference"]), str(k["reference_why"]),
                    None if k["reference_distance_m"] is None else float(k["reference_distance_m"]),
                    int(k["depth"]),
                    tuple(Dependency(str(d["skill"]), str(d["why"]), str(d["object"]))
                          for d in k["after"]))
        actions = tuple(AdaptedAction(int(a["index"]), str(a["relative_object"]),
                                      Pose.from_array(a["goal_offset"])) for a in k["actions"])
        components.append(Component(step, Pose.from_array(k["goal_offset"]), actions,
                                    str(k["skill_version"])))
    return Composite(str(record["composite"]), scene, tuple(components),
                     tuple((str(a["skill"]), str(a["object"])) for a in record["alternatives"]),
                     facts, float(record["collision_distance_m"]), str(record.get("created", "")))


def save_composite(kb: KnowledgeBase, composite: Composite) -> Path:
    return kb.save_composite(composite.name, composite_to_record(composite), composite.facts)


def load_composite(kb: KnowledgeBase, name: str) -> Composite:
    """A stored composite with its adapted skills, from the component skills in ``kb``.

    Raises:
        KnowledgeBaseError: the record is corrupt, a component skill is gone, or it was
            re-learned since the composite was composed (its adapted offsets would be stale).
    """
    record, facts = kb.load_composite(name)
    try:
        composite = composite_from_record(record, facts)
    except (KeyError, TypeError, ValueError, SceneError) as exc:
        raise KnowledgeBaseError(f"composite {name!r} in {kb.root} is corrupt: {exc}") from None
    skills = []
    for k in composite.components:
        if k.step.skill not in kb:
            raise KnowledgeBaseError(f"composite {name!r} uses skill {k.step.skill!r}, which is no "
                                     f"longer in {kb.root}: re-learn it or compose again")
        now = kb.version(k.step.skill)
        if k.skill_version and now != k.skill_version:
            raise KnowledgeBaseError(
                f"composite {name!r} was composed from skill {k.step.skill!r} version "
                f"{k.skill_version}; {kb.root} now holds version {now}: compose again "
                f"(cobt compose SCENE.json --name {name})")
        skill = kb.load(k.step.skill)
        skills.append(adapted_skill(skill, k.step.reference, k.goal_offset, k.actions))
    return dataclasses.replace(composite, skills=tuple(skills))


# --- explanations -----------------------------------------------------------------------------


def explain(composite: Composite) -> dict[str, Any]:
    """Why this order and why each reference, from the logic: the stored facts are solved again
    and the atoms quoted (``atoms``) beside their reading in words (``text``)."""
    atoms = asp.solve_composition(texts=[composite.facts])
    goals = {k.step.skill: k.step.memorised_goal for k in composite.components}
    summaries = [SkillSummary(s, "", g, (), ()) for s, g in goals.items()]
    result = plan_from_atoms(composite.scene, atoms, summaries, composite.facts,
                             composite.collision_distance_m)
    steps = []
    for i, step in enumerate(result.steps):
        previous = result.steps[i - 1] if i > 0 else None
        steps.append({
            "position": step.position,
            "skill": step.skill,
            "target": step.target,
            "reference": step.reference,
            "why_reference": _reference_text(step),
            "why_order": _order_text(step, previous, composite.scene),
            "atoms": [str(a.raw) for a in (*atoms.matches, *atoms.references, *atoms.before,
                                           *atoms.depths, *atoms.positions)
                      if step.skill in (getattr(a, "s", None), getattr(a, "b", None))],
        })
    alternatives = [
        f"{s} also carries {o}, but {next(k.step.skill for k in composite.components if k.step.target == o)} "
        "was preferred (a skill whose memorised goal object is in the scene first, then by name)"
        for s, o in result.alternatives
    ]
    return {"composite": composite.name, "steps": steps, "alternatives": alternatives}


def _reference_text(step: Step) -> str:
    if step.reference_why == "memorised_goal":
        return (f"{step.reference} is the memorised goal object of {step.skill} (where {step.target} "
                "ended in its demonstration) and it is in the goal scene")
    return (f"the memorised goal object {step.memorised_goal} is not in the goal scene; "
            f"{step.reference} is the nearest scene object its demonstration did not involve, "
            f"{step.reference_distance_m * 1000:.0f} mm from {step.target}'s place")


def _order_text(step: Step, previous: Step | None, scene: GoalScene) -> str:
    waits = [f"runs after {d.skill}: " + _WHY_TEXT[d.why].format(obj=d.obj, skill=d.skill)
             for d in step.after]
    if previous is None:
        return "; ".join(waits) or "runs first: no skill has to run before it"
    if previous.skill not in {d.skill for d in step.after} and previous.depth == step.depth:
        listed = (f"no dependency orders it against {previous.skill}; the goal scene lists "
                  f"{previous.target} before {step.target}")
        waits.append(listed)
    elif not waits:
        waits.append(f"no skill has to run before it; it follows {previous.skill}")
    return "; ".join(waits)


def explanation_text(e: Mapping[str, Any]) -> str:
    lines = [f"composite {e['composite']}: {len(e['steps'])} skill(s), in this order"]
    for s in e["steps"]:
        lines.append(f"{s['position']}. {s['skill']} places {s['target']} relative to {s['reference']}")
        lines.append(f"   reference: {s['why_reference']}")
        lines.append(f"   order: {s['why_order']}")
        lines.append(f"   atoms: {' '.join(a + '.' for a in s['atoms'])}")
    lines += [f"note: {a}" for a in e["alternatives"]]
    return "\n".join(lines)


def components_table(c: Composite) -> str:
    rows = [("#", "skill", "places", "relative to", "because", "after")]
    for k in c.components:
        s = k.step
        why = ("memorised goal" if s.reference_why == "memorised_goal"
               else f"nearest ({s.reference_distance_m * 1000:.0f} mm)")
        rows.append((str(s.position), s.skill, s.target, s.reference, why,
                     ", ".join(sorted({d.skill for d in s.after})) or "—"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(v.ljust(w) for v, w in zip(r, widths, strict=True)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


# --- goal scenes from the simulator -----------------------------------------------------------

SETTLE_CAPTURE_S = 1.0  # s of physics after placing objects, before their poses are read


def capture_scene(task: str, seed: int = 0) -> GoalScene:
    """A goal scene from a simulated arrangement of ``task``'s objects, after physics settled.

    Uses ``cobt.sim.tasks.goal_arrangement(task, rng)`` when the simulator provides it; for
    pick_place without it, the cube is dropped into the tray (seeded random spot and turn inside
    it) and left to settle.
    """
    from .errors import SimulationError
    from .sim import tasks

    rng = np.random.default_rng(seed)
    tasks.get_task(task)
    arrangement = getattr(tasks, "goal_arrangement", None)
    poses = None
    if arrangement is not None:
        try:
            poses = arrangement(task, rng)
        except SimulationError:
            if task != "pick_place":
                raise
    if poses is None:
        if task != "pick_place":
            raise SceneError(f"task {task!r} has no goal arrangement: the simulator provides "
                             "cobt.sim.tasks.goal_arrangement for it, or this CoBT lacks it; "
                             "pick_place is arranged here")
        poses = _pick_place_arrangement(rng, seed)
    return GoalScene(tuple(SceneObject(n, Pose.of(p.position, p.quaternion)) for n, p in poses.items()),
                     source=f"{task} (seed {seed})")


def _pick_place_arrangement(rng: np.random.Generator, seed: int) -> dict[str, Pose]:
    import mujoco

    from .geometry import quat_from_yaw
    from .sim import model as mdl
    from .sim.robot import SimRobot
    from .sim.tasks import sample_placements

    robot = SimRobot("pick_place", placements=sample_placements("pick_place", rng), seed=seed)
    tray = robot.object_pose("tray")
    margin = mdl.CUBE_HALF * np.sqrt(2) + 0.005
    hx, hy = mdl.TRAY_INNER_HALF
    spot = (rng.uniform(-hx + margin, hx - margin), rng.uniform(-hy + margin, hy - margin),
            mdl.CUBE_HALF + 0.001)
    cube = tray.compose(Pose.of(spot, quat_from_yaw(rng.uniform(-0.4, 0.4))))
    # The world frame is the robot base frame (cobt.sim.model); the cube's free joint holds its
    # world pose. It is set 1 mm above the tray floor and falls into place.
    m, d = robot.model, robot.data
    joint = m.body_jntadr[m.body("cube").id]
    adr, dof = m.jnt_qposadr[joint], m.jnt_dofadr[joint]
    d.qpos[adr:adr + 3] = cube.position
    d.qpos[adr + 3:adr + 7] = cube.quaternion
    d.qvel[dof:dof + 6] = 0.0
    mujoco.mj_forward(m, d)
    robot.step(int(round(SETTLE_CAPTURE_S / robot.dt)))
    return {n: robot.object_pose(n) for n in robot.object_names}


# --- the cobt commands (registered in cobt.cli) -----------------------------------------------


def command_compose(args) -> int:
    """``cobt compose SCENE.json --name NAME``: compose, print, store."""
    from .knowledge_base import KnowledgeBase
    from .tree import render_text

    kb = KnowledgeBase(args.kb)
    scene = load_scene(args.scene)
    composite = compose_from_kb(scene, args.name, kb, args.collision_distance)
    path = save_composite(kb, composite)
    if args.json:
        print(json.dumps(dict(composite_to_record(composite), stored=str(path),
                              timing_s=composite.timing_s), indent=2))
        return 0
    t = composite.timing_s
    print(f"composed {composite.name!r} from {scene.source}: {len(composite.components)} skill(s) "
          f"for {len(scene.objects)} scene object(s), {len(kb.names())} skill(s) in the knowledge "
          f"base ({t['total'] * 1000:.0f} ms, logic {t['logic'] * 1000:.0f} ms) -> {path}")
    print(components_table(composite))
    for s, o in composite.alternatives:
        print(f"note: {s} also carries {o}; not chosen (cobt explain {composite.name})")
    print()
    print(render_text(composite.tree()))
    return 0


def command_scene_capture(args) -> int:
    """``cobt scene capture TASK -o SCENE.json``: a goal scene from a simulated arrangement."""
    scene = capture_scene(args.task, args.seed)
    path = save_scene(scene, args.output)
    print(f"captured the goal arrangement of {args.task} (seed {args.seed}) -> {path}")
    for o in scene.objects:
        p, q = o.pose.position, o.pose.quaternion
        print(f"  {o.name:<12} position ({p[0]:+.3f}, {p[1]:+.3f}, {p[2]:+.3f}) m  "
              f"quaternion ({q[0]:.3f}, {q[1]:.3f}, {q[2]:.3f}, {q[3]:.3f})")
    return 0


def command_show(args, kb: KnowledgeBase) -> int:
    """``cobt show NAME`` for a composite: its components and its tree."""
    from .tree import render_text, to_btcpp_xml

    if getattr(args, "plot", None):
        raise CompositionError(f"--plot draws one demonstration; {args.name!r} is a composite of "
                               f"{', '.join(_component_names(kb, args.name))}: plot each of those")
    if getattr(args, "tree", None):
        from .figures import figure_path

        figure_path(args.tree)
    composite = load_composite(kb, args.name)
    print(f"composite {composite.name}: {len(composite.components)} skill(s), composed from "
          f"{composite.scene.source or 'a goal scene'} ({composite.created})")
    print(components_table(composite))
    print()
    root = composite.tree()
    print(render_text(root))
    if getattr(args, "xml", None):
        Path(args.xml).write_text(to_btcpp_xml(root, composite.name))
        print(f"BehaviorTree.CPP v4 XML -> {args.xml}")
    if getattr(args, "tree", None):
        from .figures import tree_figure

        drawn = tree_figure(root, args.tree, title=f"composite {composite.name}: "
                            f"{', '.join(s.name for s in composite.skills)}")
        print(f"tree -> {drawn.path} ({drawn.summary})")
    return 0


def command_explain(args, kb: KnowledgeBase) -> int:
    """``cobt explain NAME`` for a composite: why this order and why each reference."""
    import sys

    if getattr(args, "action", None) or getattr(args, "why_not", None):
        print(f"cobt: error: {args.name!r} is a composite skill: --action and --why-not apply to "
              f"its component skills ({', '.join(_component_names(kb, args.name))})",
              file=sys.stderr)
        return 2
    composite = load_composite(kb, args.name)
    e = explain(composite)
    print(json.dumps(e, indent=2) if args.json else explanation_text(e))
    return 0


def _component_names(kb: KnowledgeBase, name: str) -> list[str]:
    record, _ = kb.load_composite(name)
    return [str(k.get("skill")) for k in record.get("components", ())]


def command_run(args, kb: KnowledgeBase) -> int:
    """``cobt run NAME --task TASK`` for a composite: trials in fresh simulated scenes."""
    import sys

    from .composite import COMPOSITE_EVALUATIONS, CompositeReactiveHarness, run_composite_trial

    composite = load_composite(kb, args.name)
    if args.reverse:
        print(f"cobt: error: --reverse applies to single skills; {args.name!r} is a composite "
              "(its trials place every object at random)", file=sys.stderr)
        return 2
    if args.reactive and args.task not in COMPOSITE_EVALUATIONS:
        print(f"cobt: error: --reactive for a composite needs a task with composite reactive "
              f"moves ({', '.join(COMPOSITE_EVALUATIONS)}), not {args.task!r}", file=sys.stderr)
        return 2
    conflicted = [s.name for s in composite.skills if s.conflicted]
    if conflicted and not args.force:
        print(f"cobt: composite {args.name!r} uses skill(s) with conflicts ({', '.join(conflicted)}); "
              "its tree may loop. Re-learn them, or pass --force to run it anyway.", file=sys.stderr)
        return 2
    ok = 0
    for k in range(args.trials):
        seed = args.seed + k
        perturb = None
        if args.reactive:
            spec = COMPOSITE_EVALUATIONS[args.task]
            perturb = CompositeReactiveHarness(composite.skills, args.task, seed,
                                               spec.reactive_moves, spec.layout_rule())
        evaluation = COMPOSITE_EVALUATIONS.get(args.task)
        r = run_composite_trial(composite.name, composite.skills, args.task, seed,
                                render=args.render if k == 0 else None, perturb=perturb,
                                judge_task=evaluation is not None,
                                judge_places=evaluation is None or evaluation.judge_places)
        ok += r.success
        mark = "ok  " if r.success else "FAIL"
        print(f"trial {k + 1:>3}/{args.trials} seed {seed:<5} {mark} {r.sim_time_s:6.1f} s sim "
              f"{r.wall_time_s:5.1f} s wall  {r.reason}", flush=True)
    if args.render:
        print(f"trial 1 drawn in {args.render}")
    print(f"{ok}/{args.trials} succeeded")
    return 0 if ok == args.trials else 1


def register(sub, add, kb_arg) -> None:
    """Add ``cobt compose`` and ``cobt scene capture`` to the cobt command's subparsers."""
    import argparse

    def metres(text: str) -> float:
        try:
            v = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r} is not a number (metres)") from None
        if not 0.0 <= v <= 0.5:
            raise argparse.ArgumentTypeError(f"{v} m is outside 0–0.5 m")
        return v

    sp = add("compose", command_compose, "compose a goal scene from the skills in the knowledge base",
             "Match each object of the goal scene to the skill that carries it, express its new goal "
             "relative to a reference object (the skill's memorised goal object if it is in the "
             "scene, else the nearest object no skill moves), order the skills (logic/"
             "composition.lp) and store the composite skill. SCENE.json: {\"format\": "
             "\"cobt-scene\", \"version\": 1, \"objects\": {\"cube\": {\"position\": [x, y, z], "
             "\"quaternion\": [w, x, y, z], \"role\": \"place\"}, ...}} in the robot base frame; "
             "role is optional (place or reference).")
    sp.add_argument("scene", metavar="SCENE.json", help="the goal scene")
    sp.add_argument("--name", required=True, help="the composite skill's name in the knowledge base")
    kb_arg(sp)
    sp.add_argument("--collision-distance", type=metres, default=COLLISION_DISTANCE_M, metavar="M",
                    help=f"placed objects closer than this collide (default {COLLISION_DISTANCE_M} m)")
    sp.add_argument("--json", action="store_true", help="print the stored record as JSON")

    sp = add("scene", None, "goal scenes: capture one from a simulated arrangement")
    scene_sub = sp.add_subparsers(dest="scene_command", metavar="ACTION")
    scene_sub.required = True
    cap = scene_sub.add_parser(
        "capture", help="save a goal scene from the simulator's goal arrangement of a task",
        description="Arrange the task's objects as its goal in simulation (pick_place: the cube "
                    "dropped into the tray), let physics settle and write their poses as a goal "
                    "scene.")
    cap.set_defaults(fn=command_scene_capture)
    cap.add_argument("task", help="the task whose goal arrangement to capture (e.g. pick_place)")
    cap.add_argument("-o", "--output", required=True, metavar="SCENE.json", help="where to write it")
    cap.add_argument("--seed", type=int, default=0, help="varies the arrangement (default 0)")


# --- the composition benchmark (cobt bench) ---------------------------------------------------


def renamed(skill: Skill, name: str, names: Mapping[str, str]) -> Skill:
    """``skill`` stored as ``name`` with its objects renamed by ``names`` (old -> new): the same
    demonstration taught about other objects (the composition benchmark's knowledge base)."""
    def n(o: str) -> str:
        return names.get(o, o)

    actions = tuple(dataclasses.replace(a, primitive=dataclasses.replace(
        a.primitive, relative_object=n(a.primitive.relative_object))) for a in skill.actions)
    grounder = dataclasses.replace(skill.grounder, roles=Roles(n(skill.target), n(skill.goal)))
    return dataclasses.replace(skill, name=name, target=n(skill.target), goal=n(skill.goal),
                               objects=tuple(n(o) for o in skill.objects), grounder=grounder,
                               actions=actions)


def bench_composition(skill: Skill, kb_dir: str | Path, n_skills: int = 200, n_objects: int = 20,
                      repeats: int = 5, out: Callable[[str], None] = print) -> dict[str, Any]:
    """Compose an ``n_objects`` goal scene (2 trays, the rest pieces on them) against a knowledge
    base of ``n_skills`` skills (``skill`` renamed: piece k → tray k mod 2, half the pieces
    carried by two skills). Prints and returns the median wall time per stage, seconds."""
    from .knowledge_base import KnowledgeBase

    kb = KnowledgeBase(kb_dir)
    n_pieces = n_skills // 2
    for i in range(n_skills):
        kb.save(renamed(skill, f"s{i:03d}", {skill.target: f"piece{i % n_pieces}",
                                              skill.goal: f"tray{i % 2}"}))
    objects = [SceneObject(f"tray{k}", Pose.of([0.35 + 0.2 * k, -0.3, 0.01])) for k in range(2)]
    for i in range(n_objects - 2):
        tray = objects[i % 2].pose.position
        objects.append(SceneObject(f"piece{i}", Pose.of(tray + [0.05 * (i // 2 % 3) - 0.05,
                                                                0.05 * (i // 6) - 0.05, 0.02])))
    scene = GoalScene(tuple(objects), "benchmark scene")
    runs = [compose_from_kb(scene, "bench_composite", kb).timing_s for _ in range(repeats)]
    median = {k: float(np.median([r[k] for r in runs])) for k in runs[0]}
    out(f"composition ({n_objects}-object goal scene, {n_skills}-skill knowledge base, median of "
        f"{repeats}): total {median['total'] * 1000:.0f} ms (read {median['read'] * 1000:.0f} ms, "
        f"facts {median['facts'] * 1000:.0f} ms, logic {median['logic'] * 1000:.0f} ms, adapt "
        f"{median['adapt'] * 1000:.0f} ms) for {n_objects - 2} matched skills")
    return median
