"""``with obj:`` for the classes that have a ``close()`` (as :class:`io.IOBase` gives files)."""

from __future__ import annotations

from typing import TypeVar

C = TypeVar("C", bound="Closing")


class Closing:
    """A base for a class with ``close()``: used as a context manager, it is itself and is
    closed when the block ends, however it ends."""

    def close(self) -> None:
        raise NotImplementedError

    def __enter__(self: C) -> C:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
