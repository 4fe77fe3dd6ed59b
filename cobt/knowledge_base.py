"""The knowledge base (design §8): a directory of learned skills, durable and readable by a person.

Layout (format version 1; documented in ``kb/README.md``)::

    KB/
      <skill>            -> .store/<skill>.<stamp>   (a symlink: the current version)
      .store/<skill>.<stamp>/
          skill.json       metadata, boundaries, states, conditions, primitives (no weights)
          facts.lp         the ASP facts the conditions were derived from
          derived.lp       the skill-scoped facts `cobt query` reads (a cache; rebuilt if missing)
          primitives.npz   DMP weights, one array per action (never pickle)
      composites/<name>  -> .store/<name>.<stamp>   a composite skill (design §9), written alike:
          composite.json   the goal scene, component skills (name, version), references, adapted
                           goal offsets, order
          facts.lp         the ASP facts the composition was derived from

A write builds a complete new version directory, fsyncs it, then swaps the symlink atomically with
``os.replace``: an interrupted write leaves the previous version (or nothing) in place, never a
half-written skill. The default KB is ``$COBT_KB`` if set, else ``./kb``.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import time
import uuid
from pathlib import Path

import numpy as np

from .conditions import Conflict
from .errors import KnowledgeBaseError, SkillNotFoundError
from .geometry import Pose
from .grounding import GroundedState, Grounder, Roles
from .primitives import Primitive
from .query import DERIVED_FILE, derived_facts
from .skill import AppliedRepair, LearnedAction, Measurements, Skill, TreeSpec

FORMAT = "cobt-skill"
FORMAT_VERSION = 1
STORE = ".store"
NAME_RE = re.compile(r"^[A-Za-z][A-Za-z0-9_-]{0,63}$")
COMPOSITES = "composites"
COMPOSITE_FILE = "composite.json"
COMPOSITE_FORMAT = "cobt-composite"
COMPOSITE_VERSION = 1


def default_kb_dir() -> Path:
    return Path(os.environ.get("COBT_KB", "kb"))


def check_name(name: str) -> str:
    if not isinstance(name, str) or not NAME_RE.match(name):
        raise KnowledgeBaseError(
            f"skill name {name!r} is not valid: use 1–64 letters, digits, '_' or '-', starting with a letter"
        )
    return name


class KnowledgeBase:
    """Skills stored under ``root``."""

    def __init__(self, root: str | Path | None = None):
        self.root = Path(root) if root is not None else default_kb_dir()
        if self.root.exists() and not self.root.is_dir():
            raise KnowledgeBaseError(f"knowledge base {self.root} is a file, not a directory")

    # -- listing ---------------------------------------------------------------------------------
    def names(self) -> list[str]:
        if not self.root.is_dir():
            return []
        return sorted(p.name for p in self.root.iterdir() if p.is_symlink() and NAME_RE.match(p.name))

    def __contains__(self, name: str) -> bool:
        return (self.root / name).is_symlink()

    def path(self, name: str) -> Path:
        link = self.root / check_name(name)
        if not link.is_symlink():
            known = self.names()
            hint = f"; stored skills: {', '.join(known)}" if known else "; the knowledge base is empty"
            raise SkillNotFoundError(f"no skill {name!r} in {self.root}{hint}")
        return link.resolve()

    # -- writing ---------------------------------------------------------------------------------
    def save(self, skill: Skill) -> Path:
        """Store ``skill`` durably, replacing any previous version of that name atomically."""
        check_name(skill.name)
        store = self.root / STORE
        store.mkdir(parents=True, exist_ok=True)
        version = store / f"{skill.name}.{time.strftime('%Y%m%dT%H%M%S')}.{uuid.uuid4().hex[:8]}"
        tmp = store / f".tmp-{uuid.uuid4().hex}"
        tmp.mkdir()
        try:
            meta, arrays = skill_to_record(skill)
            _write(tmp / "skill.json", json.dumps(meta, indent=2) + "\n")
            _write(tmp / "facts.lp", skill.facts)
            _write(tmp / DERIVED_FILE, derived_facts(skill))
            with open(tmp / "primitives.npz", "wb") as f:
                np.savez(f, **arrays)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, version)
            link_tmp = self.root / f".link-{uuid.uuid4().hex}"
            os.symlink(os.path.join(STORE, version.name), link_tmp)
            old = (self.root / skill.name).resolve() if skill.name in self else None
            os.replace(link_tmp, self.root / skill.name)
            _fsync_dir(self.root)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if old is not None and old != version:
            shutil.rmtree(old, ignore_errors=True)
        return self.root / skill.name

    def delete(self, name: str) -> None:
        target = self.path(name)
        os.unlink(self.root / name)
        shutil.rmtree(target, ignore_errors=True)

    # -- reading ---------------------------------------------------------------------------------
    def load(self, name: str) -> Skill:
        d = self.path(name)
        meta = self.record(name)
        try:
            facts = (d / "facts.lp").read_text()
            with np.load(d / "primitives.npz", allow_pickle=False) as npz:
                arrays = {k: npz[k] for k in npz.files}
            return skill_from_record(meta, arrays, facts)
        except (OSError, ValueError, KeyError, TypeError) as exc:
            raise KnowledgeBaseError(f"skill {name!r} in {d} is corrupt: {exc}") from None

    def record(self, name: str) -> dict:
        """The skill's ``skill.json`` alone (no weights, no facts): enough to match it against a
        goal scene without loading it."""
        d = self.path(name)
        try:
            meta = json.loads((d / "skill.json").read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise KnowledgeBaseError(f"skill {name!r} in {d} is corrupt: skill.json unreadable ({exc})") from None
        if not isinstance(meta, dict) or meta.get("format") != FORMAT:
            raise KnowledgeBaseError(f"skill {name!r} in {d} is corrupt: not a {FORMAT} record")
        version = meta.get("version")
        if not isinstance(version, int) or version > FORMAT_VERSION:
            raise KnowledgeBaseError(
                f"skill {name!r} was written by a newer CoBT (format version {version}); this CoBT "
                f"reads versions up to {FORMAT_VERSION}: upgrade CoBT"
            )
        return meta

    def version(self, name: str) -> str:
        """The stored version of a skill (its directory under ``.store``): changes on every save."""
        return self.path(name).name

    def facts(self, name: str) -> str:
        return (self.path(name) / "facts.lp").read_text()

    # -- composite skills ------------------------------------------------------------------------
    # A composite (design §9) references its component skills by name and version; it lives under
    # composites/, written like a skill: a complete version directory, then an atomic symlink swap.
    def composite_names(self) -> list[str]:
        d = self.root / COMPOSITES
        if not d.is_dir():
            return []
        return sorted(p.name for p in d.iterdir() if p.is_symlink() and NAME_RE.match(p.name))

    def has_composite(self, name: str) -> bool:
        return isinstance(name, str) and bool(NAME_RE.match(name)) and (self.root / COMPOSITES / name).is_symlink()

    def save_composite(self, name: str, record: dict, facts: str) -> Path:
        """Store a composite's ``composite.json`` record and the ASP ``facts.lp`` it was composed
        from, replacing any previous version of that name atomically."""
        check_name(name)
        if name in self:
            raise KnowledgeBaseError(
                f"{name!r} is a skill in {self.root}; choose another name for the composite"
            )
        links = self.root / COMPOSITES
        store = links / STORE
        store.mkdir(parents=True, exist_ok=True)
        version = store / f"{name}.{time.strftime('%Y%m%dT%H%M%S')}.{uuid.uuid4().hex[:8]}"
        tmp = store / f".tmp-{uuid.uuid4().hex}"
        tmp.mkdir()
        try:
            _write(tmp / COMPOSITE_FILE, json.dumps(record, indent=2) + "\n")
            _write(tmp / "facts.lp", facts)
            os.replace(tmp, version)
            link_tmp = links / f".link-{uuid.uuid4().hex}"
            os.symlink(os.path.join(STORE, version.name), link_tmp)
            old = (links / name).resolve() if self.has_composite(name) else None
            os.replace(link_tmp, links / name)
            _fsync_dir(links)
        except BaseException:
            shutil.rmtree(tmp, ignore_errors=True)
            raise
        if old is not None and old != version:
            shutil.rmtree(old, ignore_errors=True)
        return links / name

    def load_composite(self, name: str) -> tuple[dict, str]:
        """A composite's record (``composite.json``, format checked) and its stored facts."""
        if not self.has_composite(name):
            known = self.composite_names()
            hint = f"; stored composites: {', '.join(known)}" if known else "; none is stored"
            raise SkillNotFoundError(f"no composite skill {name!r} in {self.root}{hint}")
        d = (self.root / COMPOSITES / name).resolve()
        try:
            record = json.loads((d / COMPOSITE_FILE).read_text())
            facts = (d / "facts.lp").read_text()
        except (OSError, json.JSONDecodeError) as exc:
            raise KnowledgeBaseError(f"composite {name!r} in {d} is corrupt: {exc}") from None
        if not isinstance(record, dict) or record.get("format") != COMPOSITE_FORMAT:
            raise KnowledgeBaseError(f"composite {name!r} in {d} is corrupt: not a {COMPOSITE_FORMAT} record")
        version = record.get("version")
        if not isinstance(version, int) or version > COMPOSITE_VERSION:
            raise KnowledgeBaseError(
                f"composite {name!r} was written by a newer CoBT (format version {version}); this "
                f"CoBT reads versions up to {COMPOSITE_VERSION}: upgrade CoBT"
            )
        return record, facts

    def delete_composite(self, name: str) -> None:
        self.load_composite(name)
        link = self.root / COMPOSITES / name
        target = link.resolve()
        os.unlink(link)
        shutil.rmtree(target, ignore_errors=True)


def skill_to_record(skill: Skill) -> tuple[dict, dict[str, np.ndarray]]:
    arrays = {f"weights_{a.index}": a.primitive.weights for a in skill.actions}
    meta = {
        "format": FORMAT,
        "version": FORMAT_VERSION,
        "skill": skill.name,
        "target": skill.target,
        "goal": skill.goal,
        "objects": list(skill.objects),
        "source": skill.source,
        "source_sha256": skill.source_sha256,
        "created": skill.created,
        "n_samples": skill.n_samples,
        "boundaries": list(skill.boundaries),
        "times": list(skill.times),
        "states": [s.as_dict() for s in skill.states],
        "grounding": {
            "threshold_m": skill.grounder.threshold,
            "gripper_threshold": skill.grounder.gripper_threshold,
            "goal_offset": skill.grounder.goal_offset.as_array().tolist(),
        },
        "actions": [
            {
                "index": a.index,
                "label": a.label,
                "start": a.start,
                "end": a.end,
                "t_start": a.t_start,
                "t_end": a.t_end,
                "pre": a.pre,
                "eff": a.eff,
                "primitive": {
                    "relative_object": a.primitive.relative_object,
                    "goal_offset": a.primitive.goal_offset.as_array().tolist(),
                    "duration_s": a.primitive.duration,
                    "heading_rad": a.primitive.heading,
                    "n_weights": a.primitive.n_weights,
                    "gripper_before": a.primitive.gripper_before,
                    "gripper_after": a.primitive.gripper_after,
                    "switch_fraction": a.primitive.switch_fraction,
                },
            }
            for a in skill.actions
        ],
        "conflicts": [c.as_dict() for c in skill.conflicts],
        "timing_s": skill.timing_s,
    }
    # Optional keys: skills stored before they existed load without them.
    if skill.measurements is not None:
        meta["measurements"] = skill.measurements.as_dict()
    if skill.repairs:
        meta["repairs"] = [r.as_dict() for r in skill.repairs]
    if skill.tree is not None:
        meta["tree"] = skill.tree.as_dict()
    return meta, arrays


def skill_from_record(meta: dict, arrays: dict[str, np.ndarray], facts: str) -> Skill:
    g = meta["grounding"]
    grounder = Grounder(Roles(meta["target"], meta["goal"]), Pose.from_array(g["goal_offset"]),
                        float(g["threshold_m"]), float(g["gripper_threshold"]))
    actions = []
    for a in meta["actions"]:
        p = a["primitive"]
        prim = Primitive(
            action=int(a["index"]),
            relative_object=str(p["relative_object"]),
            goal_offset=Pose.from_array(p["goal_offset"]),
            duration=float(p["duration_s"]),
            heading=float(p["heading_rad"]),
            weights=np.asarray(arrays[f"weights_{a['index']}"], float),
            n_weights=int(p["n_weights"]),
            gripper_before=float(p["gripper_before"]),
            gripper_after=float(p["gripper_after"]),
            switch_fraction=float(p["switch_fraction"]),
        )
        actions.append(LearnedAction(int(a["index"]), int(a["start"]), int(a["end"]),
                                     float(a["t_start"]), float(a["t_end"]), dict(a["pre"]),
                                     dict(a["eff"]), prim))
    conflicts = tuple(
        Conflict(c["kind"], tuple(c["actions"]), tuple(c["variables"]), tuple(c["times"]), c["message"])
        for c in meta["conflicts"]
    )
    return Skill(
        name=meta["skill"],
        target=meta["target"],
        goal=meta["goal"],
        source=meta["source"],
        n_samples=int(meta["n_samples"]),
        boundaries=tuple(int(b) for b in meta["boundaries"]),
        times=tuple(float(t) for t in meta["times"]),
        states=tuple(GroundedState(s["g"], s["o"], s["e"]) for s in meta["states"]),
        actions=tuple(actions),
        conflicts=conflicts,
        grounder=grounder,
        facts=facts,
        objects=tuple(meta["objects"]),
        timing_s=dict(meta.get("timing_s", {})),
        source_sha256=meta.get("source_sha256", ""),
        created=meta.get("created", ""),
        measurements=Measurements.from_dict(meta["measurements"]) if meta.get("measurements") else None,
        repairs=tuple(AppliedRepair.from_dict(r) for r in meta.get("repairs", ())),
        tree=TreeSpec.from_dict(meta["tree"]) if meta.get("tree") else None,
    )


def _write(path: Path, text: str) -> None:
    with open(path, "w") as f:
        f.write(text)
        f.flush()
        os.fsync(f.fileno())


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)
