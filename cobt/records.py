"""JSON at the edges: the JSON-ready dicts of the frozen dataclasses the stages return (``as_dict``
of conflicts and explanations, one conversion instead of one hand-written dict per class,
inherited from :class:`JsonRecord`), the dataclasses read back from stored records field by field
(:func:`from_json_dict`), and the JSON input files read at the boundary."""

from __future__ import annotations

import dataclasses
import json
import types
import typing
from collections.abc import Callable, Collection, Mapping
from pathlib import Path
from typing import Any, TypeVar

_R = TypeVar("_R")


def as_json_dict(record: Any, skip: Collection[str] = ()) -> dict[str, Any]:
    """The fields of the dataclass instance ``record`` but ``skip``, in declaration order, as a
    dict: a tuple becomes a list, each of its items that has ``as_dict`` that item's dict."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(record):
        if f.name not in skip:
            value = getattr(record, f.name)
            out[f.name] = [_item(v) for v in value] if isinstance(value, tuple) else value
    return out


def from_json_dict(cls: type[_R], record: Mapping[str, Any], **given: Any) -> _R:
    """The dataclass ``cls`` of a stored JSON ``record``: each field but those ``given`` read from
    the key of its name and converted by its annotation (``int``, ``float``, ``str``, ``dict``,
    or one of those or None). Raises KeyError for a missing key, TypeError or ValueError for a
    value that does not convert."""
    values = {
        name: _converted(kind, record[name])
        for name, kind in _field_types(cls).items()
        if name not in given
    }
    return cls(**values, **given)


def _field_types(cls: type) -> dict[str, Any]:
    hints = typing.get_type_hints(cls)
    return {f.name: hints[f.name] for f in dataclasses.fields(cls)}


def _converted(kind: Any, value: Any) -> Any:
    if isinstance(kind, types.UnionType):  # X | None
        if value is None:
            return None
        kind = next(k for k in typing.get_args(kind) if k is not type(None))
    convert = typing.get_origin(kind) or kind
    if convert not in (int, float, str, dict):
        raise TypeError(f"a {kind} is not read from JSON by its annotation: give it")
    return convert(value)


def read_json(
    path: Path,
    error: Callable[[str], Exception],
    unreadable: str,
    object_pairs_hook: Callable[[list[tuple[str, Any]]], Any] | None = None,
) -> Any:
    """The JSON value in the file at ``path``. Raises ``error``: ``unreadable`` (a message with
    ``{path}`` and ``{why}``) when the file cannot be read, ``PATH: not valid JSON: ...`` with the
    line and column when it is not JSON."""
    try:
        text = path.read_text(encoding="utf-8")
    except OSError as exc:
        raise error(unreadable.format(path=path, why=exc.strerror or exc)) from None
    try:
        return json.loads(text, object_pairs_hook=object_pairs_hook)
    except json.JSONDecodeError as exc:
        raise error(
            f"{path}: not valid JSON: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from None


def _item(value: Any) -> Any:
    return value.as_dict() if hasattr(value, "as_dict") else value


class JsonRecord:
    """A dataclass whose ``as_dict()`` is :func:`as_json_dict` of all its fields."""

    def as_dict(self) -> dict[str, Any]:
        return as_json_dict(self)
