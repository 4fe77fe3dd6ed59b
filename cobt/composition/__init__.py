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
and conflicts; this package computes the distances the logic compares (integer millimetres,
:mod:`.plan`) and the adapted transforms (:mod:`.adapt` says how each is re-expressed).
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from datetime import datetime, timezone
from typing import TYPE_CHECKING

from ..errors import KnowledgeBaseError
from ..skill import Skill

if TYPE_CHECKING:
    from ..knowledge_base import KnowledgeBase

from ..knowledge_base import check_name
from .adapt import *  # noqa: F403
from .adapt import Component, Composite, adapt, adapted_skill
from .plan import *  # noqa: F403
from .plan import COLLISION_DISTANCE_M, CompositionError, SkillSummary, plan
from .scene import *  # noqa: F403
from .scene import GoalScene
from .store import *  # noqa: F403


def compose(
    scene: GoalScene,
    name: str,
    skills: Sequence[Skill],
    collision_distance_m: float = COLLISION_DISTANCE_M,
    versions: Mapping[str, str] | None = None,
) -> Composite:
    """Compose ``scene`` from in-memory ``skills``. Raises CompositionError on any conflict."""
    by_name = {s.name: s for s in skills}
    return _compose(
        scene,
        name,
        [SkillSummary.of(s) for s in skills],
        by_name.__getitem__,
        collision_distance_m,
        versions or {},
    )


def compose_from_kb(
    scene: GoalScene,
    name: str,
    kb: KnowledgeBase,
    collision_distance_m: float = COLLISION_DISTANCE_M,
) -> Composite:
    """Compose ``scene`` from every skill in ``kb``: the matched skills alone are loaded in full.
    Raises CompositionError on any conflict (nothing is stored here)."""
    check_name(name)
    if name in kb:
        raise KnowledgeBaseError(
            f"{name!r} is a skill in {kb.root}; choose another name for the composite"
        )
    t0 = time.perf_counter()
    names = kb.names()
    if not names:
        raise CompositionError(f"the knowledge base {kb.root} has no skills to compose from")
    summaries = [SkillSummary.from_record(kb.record(n)) for n in names]
    read = time.perf_counter() - t0
    composite = _compose(
        scene, name, summaries, kb.load, collision_distance_m, {n: kb.version(n) for n in names}
    )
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
            result.conflicts,
        )
    t0 = time.perf_counter()
    components, adapted = [], []
    for step in result.steps:
        skill = load(step.skill)
        offset, actions = adapt(skill, step.reference, scene)
        components.append(Component(step, offset, actions, versions.get(step.skill, "")))
        adapted.append(adapted_skill(skill, step.reference, offset, actions))
    timing = dict(result.timing_s, adapt=round(time.perf_counter() - t0, 5))
    return Composite(
        name,
        scene,
        tuple(components),
        result.alternatives,
        result.facts,
        collision_distance_m,
        created=datetime.now(timezone.utc).isoformat(timespec="seconds"),
        skills=tuple(adapted),
        timing_s=timing,
    )
