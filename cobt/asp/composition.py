"""The composition program's vocabulary (``logic/composition.lp``): goal-scene facts written here,
matches, references, order and conflicts read back. The skills are described with the
knowledge-base vocabulary (skill/1, target/2, goal/2, object/2, relative_object/3 of
:mod:`cobt.asp.knowledge`).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from clorm import (
    ConstantField,
    IntegerField,
    Predicate,
    combine_fields,
    field,
)

from .knowledge import KbSkill
from .solver import NameField, fact_lines, solve, typed

COMPOSITION_PROGRAMS = ("composition.lp",)
"""The program that matches a goal scene to skills, picks references and orders them."""

# Each field is annotated with the Python type of its value and defined by its clorm field
# (``k: int = field(IntegerField)``): clorm reads the field, mypy the type of the atoms read back.


class SceneObject(Predicate):
    """scene_object(O,I): O is in the goal scene, the I-th object listed (1-based)."""

    o: str = field(NameField)
    i: int = field(IntegerField)

    class Meta:
        name = "scene_object"


class SceneRole(Predicate):
    """role(O,R): the goal scene marks O with R = place or reference."""

    o: str = field(NameField)
    role: str = field(ConstantField)

    class Meta:
        name = "role"


class SceneDistance(Predicate):
    """scene_distance(O1,O2,Mm): the scene positions of O1 and O2 are Mm millimetres apart."""

    o1: str = field(NameField)
    o2: str = field(NameField)
    mm: int = field(IntegerField)

    class Meta:
        name = "scene_distance"


class CollisionDistance(Predicate):
    """collision_distance(Mm): two placed objects closer than Mm millimetres collide."""

    mm: int = field(IntegerField)

    class Meta:
        name = "collision_distance"


class Match(Predicate):
    """match(S,O): skill S places scene object O, its target."""

    s: str = field(NameField)
    o: str = field(NameField)

    class Meta:
        name = "match"


class Alternative(Predicate):
    """alternative(S,O): S carries O too, but another skill was preferred."""

    s: str = field(NameField)
    o: str = field(NameField)

    class Meta:
        name = "alternative"


class WhyMemorisedGoal(Predicate):
    """memorised_goal: the reference is the skill's memorised goal object, in the scene."""

    class Meta:
        name = "memorised_goal"


class WhyNearest(Predicate):
    """nearest(Mm): the reference is the nearest scene object the skill's demonstration did not
    involve, Mm mm from the target."""

    mm: int = field(IntegerField)

    class Meta:
        name = "nearest"


class Reference(Predicate):
    """reference(S,R,Why): skill S's new goal is expressed in the frame of R because Why."""

    s: str = field(NameField)
    r: str = field(NameField)
    why: WhyMemorisedGoal | WhyNearest = field(
        combine_fields([WhyMemorisedGoal.Field, WhyNearest.Field])
    )

    class Meta:
        name = "reference"


class WhyGoalIsReference(Predicate):
    """goal_is_reference(R): the earlier skill's memorised goal R is the later one's borrowed
    reference (the paper's rule)."""

    r: str = field(NameField)

    class Meta:
        name = "goal_is_reference"


class WhyReferenceIsTarget(Predicate):
    """reference_is_target(R): the later skill's reference R is the earlier skill's target."""

    r: str = field(NameField)

    class Meta:
        name = "reference_is_target"


class Before(Predicate):
    """before(A,B,Why): skill A must run before skill B because Why."""

    a: str = field(NameField)
    b: str = field(NameField)
    why: WhyGoalIsReference | WhyReferenceIsTarget = field(
        combine_fields([WhyGoalIsReference.Field, WhyReferenceIsTarget.Field])
    )

    class Meta:
        name = "before"


class Depth(Predicate):
    """depth(S,D): the longest chain of skills that must run before S has D skills."""

    s: str = field(NameField)
    d: int = field(IntegerField)

    class Meta:
        name = "depth"


class Position(Predicate):
    """position(S,P): skill S runs P-th (1-based)."""

    s: str = field(NameField)
    p: int = field(IntegerField)

    class Meta:
        name = "position"


class UnknownObject(Predicate):
    """unknown_object(O): O is in no skill's demonstration and not marked reference."""

    o: str = field(NameField)

    class Meta:
        name = "unknown_object"


class NoSkill(Predicate):
    """no_skill(O): O is marked role=place but no skill carries it."""

    o: str = field(NameField)

    class Meta:
        name = "no_skill"


class Collision(Predicate):
    """collision(O1,O2,Mm): placed objects O1 and O2 are only Mm millimetres apart."""

    o1: str = field(NameField)
    o2: str = field(NameField)
    mm: int = field(IntegerField)

    class Meta:
        name = "collision"


class Circular(Predicate):
    """circular(A,B): skills A and B must each run before the other."""

    a: str = field(NameField)
    b: str = field(NameField)

    class Meta:
        name = "circular"


class NoReference(Predicate):
    """no_reference(S): no other scene object to express skill S's new goal in."""

    s: str = field(NameField)

    class Meta:
        name = "no_reference"


class MissingObject(Predicate):
    """missing_object(S,A,O): action A of skill S moves relative to O, which the scene lacks."""

    s: str = field(NameField)
    a: int = field(IntegerField)
    o: str = field(NameField)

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
    return fact_lines(facts, lambda f: isinstance(f, (KbSkill, SceneObject)), COMPOSITION_HEADER)


def solve_composition(
    facts: Iterable[Predicate] = (), texts: Sequence[str] = ()
) -> CompositionAtoms:
    """Match, reference, order and conflicts of a goal scene against skills: from typed facts
    (skills in the knowledge-base vocabulary, the scene's SceneObject, SceneRole, SceneDistance
    and CollisionDistance) or from the same facts as ASP text (a composite's stored facts)."""
    atoms = typed(solve(COMPOSITION_PROGRAMS, facts, texts=texts), COMPOSITION_OUTPUT)
    return CompositionAtoms(
        matches=atoms[Match],
        alternatives=atoms[Alternative],
        references=atoms[Reference],
        before=atoms[Before],
        depths=atoms[Depth],
        positions=tuple(sorted(atoms[Position], key=lambda p: p.p)),
        unknown_objects=atoms[UnknownObject],
        no_skill=atoms[NoSkill],
        collisions=atoms[Collision],
        circular=atoms[Circular],
        no_reference=atoms[NoReference],
        missing_objects=atoms[MissingObject],
        nothing_placed=bool(atoms[NothingPlaced]),
    )
