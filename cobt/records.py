"""JSON-ready dicts of the frozen dataclasses the stages return (``as_dict`` of conflicts and
explanations): one conversion instead of one hand-written dict per class, inherited from
:class:`JsonRecord`."""

from __future__ import annotations

import dataclasses
from collections.abc import Collection
from typing import Any


def as_json_dict(record: Any, skip: Collection[str] = ()) -> dict[str, Any]:
    """The fields of the dataclass instance ``record`` but ``skip``, in declaration order, as a
    dict: a tuple becomes a list, each of its items that has ``as_dict`` that item's dict."""
    out: dict[str, Any] = {}
    for f in dataclasses.fields(record):
        if f.name not in skip:
            value = getattr(record, f.name)
            out[f.name] = [_item(v) for v in value] if isinstance(value, tuple) else value
    return out


def _item(value: Any) -> Any:
    return value.as_dict() if hasattr(value, "as_dict") else value


class JsonRecord:
    """A dataclass whose ``as_dict()`` is :func:`as_json_dict` of all its fields."""

    def as_dict(self) -> dict[str, Any]:
        return as_json_dict(self)
