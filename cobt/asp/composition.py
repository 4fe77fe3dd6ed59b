"""The composition program's vocabulary (``logic/composition.lp``): goal-scene facts written here,
matches, references, order and conflicts read back. The skills are described with the
knowledge-base vocabulary (skill/1, target/2, goal/2, object/2, relative_object/3 of
:mod:`cobt.asp.knowledge`).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

from clorm import ConstantStr, Predicate, field

from .knowledge import KbSkill
from .solver import NameField, fact_lines, solve, typed_record

COMPOSITION_PROGRAMS = ("composition.lp",)
"""The program that matches a goal scene to skills, picks references and orders them."""

# clorm infers each field from its annotation (``int`` an integer, ``ConstantStr`` a constant,
# a union of predicates one of those terms), the type mypy sees on the atoms read back; a skill or
# object name is ``field(NameField)``; ``name=`` is the predicate's name in the program.


class SceneObject(Predicate, name="scene_object"):
    """scene_object(O,I): O is in the goal scene, the I-th object listed (1-based)."""

    o: str = field(NameField)
    i: int


class SceneRole(Predicate, name="role"):
    """role(O,R): the goal scene marks O with R = place or reference."""

    o: str = field(NameField)
    role: ConstantStr


class SceneDistance(Predicate, name="scene_distance"):
    """scene_distance(O1,O2,Mm): the scene positions of O1 and O2 are Mm millimetres apart."""

    o1: str = field(NameField)
    o2: str = field(NameField)
    mm: int


class CollisionDistance(Predicate, name="collision_distance"):
    """collision_distance(Mm): two placed objects closer than Mm millimetres collide."""

    mm: int


class Match(Predicate, name="match"):
    """match(S,O): skill S places scene object O, its target."""

    s: str = field(NameField)
    o: str = field(NameField)


class Alternative(Predicate, name="alternative"):
    """alternative(S,O): S carries O too, but another skill was preferred."""

    s: str = field(NameField)
    o: str = field(NameField)


class WhyMemorisedGoal(Predicate, name="memorised_goal"):
    """memorised_goal: the reference is the skill's memorised goal object, in the scene."""


class WhyNearest(Predicate, name="nearest"):
    """nearest(Mm): the reference is the nearest scene object the skill's demonstration did not
    involve, Mm mm from the target."""

    mm: int


class Reference(Predicate, name="reference"):
    """reference(S,R,Why): skill S's new goal is expressed in the frame of R because Why."""

    s: str = field(NameField)
    r: str = field(NameField)
    why: WhyMemorisedGoal | WhyNearest


class WhyGoalIsReference(Predicate, name="goal_is_reference"):
    """goal_is_reference(R): the earlier skill's memorised goal R is the later one's borrowed
    reference (the paper's rule)."""

    r: str = field(NameField)


class WhyReferenceIsTarget(Predicate, name="reference_is_target"):
    """reference_is_target(R): the later skill's reference R is the earlier skill's target."""

    r: str = field(NameField)


class Before(Predicate, name="before"):
    """before(A,B,Why): skill A must run before skill B because Why."""

    a: str = field(NameField)
    b: str = field(NameField)
    why: WhyGoalIsReference | WhyReferenceIsTarget


class Depth(Predicate, name="depth"):
    """depth(S,D): the longest chain of skills that must run before S has D skills."""

    s: str = field(NameField)
    d: int


class Position(Predicate, name="position"):
    """position(S,P): skill S runs P-th (1-based)."""

    s: str = field(NameField)
    p: int


class UnknownObject(Predicate, name="unknown_object"):
    """unknown_object(O): O is in no skill's demonstration and not marked reference."""

    o: str = field(NameField)


class NoSkill(Predicate, name="no_skill"):
    """no_skill(O): O is marked role=place but no skill carries it."""

    o: str = field(NameField)


class Collision(Predicate, name="collision"):
    """collision(O1,O2,Mm): placed objects O1 and O2 are only Mm millimetres apart."""

    o1: str = field(NameField)
    o2: str = field(NameField)
    mm: int


class Circular(Predicate, name="circular"):
    """circular(A,B): skills A and B must each run before the other."""

    a: str = field(NameField)
    b: str = field(NameField)


class NoReference(Predicate, name="no_reference"):
    """no_reference(S): no other scene object to express skill S's new goal in."""

    s: str = field(NameField)


class MissingObject(Predicate, name="missing_object"):
    """missing_object(S,A,O): action A of skill S moves relative to O, which the scene lacks."""

    s: str = field(NameField)
    a: int
    o: str = field(NameField)


class NothingPlaced(Predicate, name="nothing_placed"):
    """nothing_placed: no scene object is the target of a skill."""


@dataclass(frozen=True)
class CompositionAtoms:
    """The typed atoms of one solve of :data:`COMPOSITION_PROGRAMS`, each tuple sorted
    (``positions`` by position; ``nothing_placed`` empty or the one atom); each field's annotation
    names its predicate (:func:`~cobt.asp.solver.typed_record`)."""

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
    nothing_placed: tuple[NothingPlaced, ...]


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
    atoms = typed_record(CompositionAtoms, solve(COMPOSITION_PROGRAMS, facts, texts=texts))
    return dataclasses.replace(atoms, positions=tuple(sorted(atoms.positions, key=lambda p: p.p)))
