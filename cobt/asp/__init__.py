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
"""

from clorm import Predicate, unify

from .composition import *  # noqa: F403
from .conditions import *  # noqa: F403
from .knowledge import *  # noqa: F403
from .query import *  # noqa: F403
from .solver import *  # noqa: F403
from .solver import _parsed  # noqa: F401 (tests clear its cache)

__all__ = ["Predicate", "unify"]
