"""Composites in the knowledge base: the ``composite.json`` record (the scene, and per component
the skill name and version, its reference and why, the adapted goal and action offsets) and the
facts it was composed from; loading rebuilds the adapted skills from the current component skills.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from ..errors import KnowledgeBaseError
from ..geometry import Pose
from ..records import from_json_dict

if TYPE_CHECKING:
    from ..knowledge_base import KnowledgeBase

from ..knowledge_base import COMPOSITE_FORMAT, COMPOSITE_VERSION
from .adapt import AdaptedAction, Component, Composite, adapted_skill
from .plan import Dependency, Step
from .scene import SceneError, scene_from_dict, scene_to_dict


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
                "actions": [
                    {
                        "index": a.index,
                        "relative_object": a.relative_object,
                        "goal_offset": _array(a.goal_offset),
                    }
                    for a in k.actions
                ],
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
        after = tuple(
            Dependency(str(d["skill"]), str(d["why"]), str(d["object"])) for d in k["after"]
        )
        step = from_json_dict(Step, k, after=after)
        actions = tuple(
            AdaptedAction(
                int(a["index"]), str(a["relative_object"]), Pose.from_array(a["goal_offset"])
            )
            for a in k["actions"]
        )
        components.append(
            Component(step, Pose.from_array(k["goal_offset"]), actions, str(k["skill_version"]))
        )
    return Composite(
        str(record["composite"]),
        scene,
        tuple(components),
        tuple((str(a["skill"]), str(a["object"])) for a in record["alternatives"]),
        facts,
        float(record["collision_distance_m"]),
        str(record.get("created", "")),
    )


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
            raise KnowledgeBaseError(
                f"composite {name!r} uses skill {k.step.skill!r}, which is no "
                f"longer in {kb.root}: re-learn it or compose again"
            )
        now = kb.version(k.step.skill)
        if k.skill_version and now != k.skill_version:
            raise KnowledgeBaseError(
                f"composite {name!r} was composed from skill {k.step.skill!r} version "
                f"{k.skill_version}; {kb.root} now holds version {now}: compose again "
                f"(cobt compose SCENE.json --name {name})"
            )
        skill = kb.load(k.step.skill)
        skills.append(adapted_skill(skill, k.step.reference, k.goal_offset, k.actions))
    return dataclasses.replace(composite, skills=tuple(skills))
