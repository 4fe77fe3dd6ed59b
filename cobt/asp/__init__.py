"""The logic layer: the one place where Python talks to clingo.

The ASP programs live in ``cobt/logic`` (package data; the repository's top-level ``logic/``).
Python values become ASP facts through clorm's typed predicates, every call grounds and solves
once, and the shown atoms come back as typed predicates. One module per concern:

- :mod:`~cobt.asp.solver`       reading and parsing the programs, grounding, solving;
- :mod:`~cobt.asp.conditions`   the condition programs' input and output predicates;
- :mod:`~cobt.asp.knowledge`    the skill-scoped predicates of the knowledge base (``derived.lp``);
- :mod:`~cobt.asp.query`        the query engine over every skill's facts;
- :mod:`~cobt.asp.composition`  the composition program's input and output predicates.

The names below are re-exported so that callers write ``asp.solve_conditions``, ``asp.Pre``.
The composition's names load their module on first use (PEP 562): learning, showing and
querying never compose, and its predicates are a fifth of the package's import time.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

from clorm import Predicate, unify

if TYPE_CHECKING:  # type checkers see every name, as the star import put them
    from .composition import *  # noqa: F403
from .conditions import *  # noqa: F403
from .knowledge import *  # noqa: F403
from .query import *  # noqa: F403
from .solver import *  # noqa: F403
from .solver import _parsed  # noqa: F401 (tests clear its cache)

__all__ = ["Predicate", "unify"]

if not TYPE_CHECKING:  # for type checkers an unknown name stays an error

    def __getattr__(name: str) -> Any:
        """A name of the composition module: the star import came first, so every other
        module's name of the same spelling is the one already here."""
        __import__(f"{__name__}.composition")  # (``from . import`` would ask this function)
        composition = sys.modules[f"{__name__}.composition"]
        if name == "composition":
            return composition
        if name.startswith("__") or not hasattr(composition, name):
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        value = getattr(composition, name)
        globals()[name] = value
        return value
