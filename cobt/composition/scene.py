"""Goal scenes (design §9): object names and poses the composite is to reach, read from and written
to the ``cobt-scene`` JSON format (version 1), validated at the boundary.
"""

from __future__ import annotations

import json
import math
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from ..demonstration import QUATERNION_TOLERANCE, NamedObjects
from ..errors import CobtError
from ..geometry import Pose
from ..records import read_json

if TYPE_CHECKING:
    pass

SCENE_FORMAT = "cobt-scene"
SCENE_VERSION = 1
ROLES = ("place", "reference")
OBJECT_NAME_RE = re.compile(r"[A-Za-z][A-Za-z0-9_-]{0,63}")


class SceneError(CobtError):
    """A goal scene file is malformed: names the file, the object, the field and what is valid."""


@dataclass(frozen=True)
class SceneObject:
    """One object of a goal scene: ``pose`` in the robot base frame (metres, unit wxyz);
    ``role`` "place" (a skill must place it), "reference" (it stays where it is, a frame for
    other goals) or None (placed when some skill carries it)."""

    name: str
    pose: Pose
    role: str | None = None


@dataclass(frozen=True)
class GoalScene(NamedObjects[SceneObject]):
    """Object names and poses the composite is to reach, in the order the scene lists them."""

    objects: tuple[SceneObject, ...]
    source: str = ""

    def no_object(self, name: str) -> SceneError:
        return SceneError(
            f"{self.source}: no object {name!r}; the scene has {', '.join(self.object_names)}"
        )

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
        raise SceneError(
            f"{source}: a goal scene is a JSON object like {example}, not {_kind(data)}"
        )
    unknown = sorted(set(data) - {"format", "version", "objects", "description"})
    if unknown:
        raise SceneError(
            f"{source}: unknown key(s) {', '.join(map(repr, unknown))}; "
            "valid keys: format, version, objects, description"
        )
    if data.get("format") != SCENE_FORMAT:
        raise SceneError(
            f'{source}: "format" is {data.get("format")!r}; a goal scene has '
            f'"format": "{SCENE_FORMAT}"'
        )
    version = data.get("version")
    if not isinstance(version, int) or isinstance(version, bool) or version < 1:
        raise SceneError(
            f'{source}: "version" is {version!r}; this CoBT reads goal scene '
            f"version {SCENE_VERSION} (an integer)"
        )
    if version > SCENE_VERSION:
        raise SceneError(
            f"{source}: goal scene version {version} was written by a newer CoBT; "
            f"this one reads version {SCENE_VERSION}: upgrade CoBT"
        )
    objects = data.get("objects")
    if not isinstance(objects, dict) or not objects:
        raise SceneError(
            f'{source}: "objects" must be a non-empty JSON object mapping names to '
            f"poses, got {_kind(objects)}"
        )
    parsed = []
    for name, entry in objects.items():
        if not OBJECT_NAME_RE.fullmatch(name):
            raise SceneError(
                f"{source}: object name {name!r} is not valid: use 1–64 letters, "
                "digits, '_' or '-', starting with a letter"
            )
        where = f"{source}: object {name!r}"
        if not isinstance(entry, dict):
            raise SceneError(
                f'{where}: expected {{"position": [x, y, z], "quaternion": '
                f"[w, x, y, z]}}, got {_kind(entry)}"
            )
        extra = sorted(set(entry) - {"position", "quaternion", "role"})
        if extra:
            raise SceneError(
                f"{where}: unknown key(s) {', '.join(map(repr, extra))}; valid keys: "
                "position, quaternion, role"
            )
        for key in ("position", "quaternion"):
            if key not in entry:
                raise SceneError(f'{where}: "{key}" is missing')
        position = _numbers(entry["position"], 3, f'{where}: "position" (metres, x y z)')
        quaternion = _numbers(entry["quaternion"], 4, f'{where}: "quaternion" (w, x, y, z)')
        norm = float(np.linalg.norm(quaternion))
        if abs(norm - 1.0) > QUATERNION_TOLERANCE:
            raise SceneError(
                f'{where}: "quaternion" {list(quaternion)} has norm {norm:.4f}; a '
                f"unit quaternion (norm 1 ± {QUATERNION_TOLERANCE}, scalar first) is "
                "required"
            )
        role = entry.get("role")
        if role is not None and role not in ROLES:
            raise SceneError(f'{where}: "role" is {role!r}; valid roles: place, reference')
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
    data = read_json(
        path, SceneError, "cannot read goal scene {path}: {why}", _no_duplicates(str(path))
    )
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
