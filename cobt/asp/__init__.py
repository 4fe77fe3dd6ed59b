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
They are loaded on first use (PEP 562): a name's module is imported when the name is first
asked for, so ``cobt learn`` never loads the composition or query predicates it does not use.
Type checkers read the star imports below; at run time :data:`_HOMES` says where each name lives,
and a name it does not list (one a submodule imports, such as ``Iterable``) loads every submodule
the way the star imports did.
"""

from __future__ import annotations

import sys
from typing import TYPE_CHECKING, Any

from clorm import Predicate, unify

if TYPE_CHECKING:
    from .composition import *  # noqa: F403
    from .conditions import *  # noqa: F403
    from .knowledge import *  # noqa: F403
    from .query import *  # noqa: F403
    from .solver import *  # noqa: F403
    from .solver import _parsed  # noqa: F401 (tests clear its cache)

__all__ = ["Predicate", "unify"]

# The submodules in the order the star imports ran (a later one's name won).
_SUBMODULES = ("composition", "conditions", "knowledge", "query", "solver")

_NAMES = {
    "solver": (
        "LOGIC UNKNOWN NameField R record_kinds typed_record fact_lines milliseconds program "
        "solve solve_optimal LogicError _parsed"
    ),
    "conditions": (
        "CONDITION_PROGRAMS WHY_NOT_PROGRAMS REPAIR_PROGRAMS Boundary Variable Holds Time Sample "
        "Inside Drop Merge Accept Target Goal Action Start Pre Eff Entails TaskGoal Livelock "
        "NoChange GoalNotReached FlipInside WhyHoldsBefore WhyChanged WhyNeededBy WhyTaskGoal "
        "Reason Ask WhyNotPresent WhyNotNoAction WhyNotEntailedBy WhyNotStartsOther "
        "WhyNotEndsOther WhyNotDropped WhyNotUnchanged WhyNotLast WhyNotNextChanges "
        "WhyNotNotLast WhyNotGoalOn WHY_NOT_KINDS WhyNot CONDITION_OUTPUT RepairAtoms "
        "ConditionAtoms condition_facts facts_text solve_conditions answers_kept solve_repairs "
        "solve_why_not GroundedState VARIABLES"
    ),
    "knowledge": (
        "KbSkill KbTarget KbGoal KbObject KbAction KbLabel KbStart KbPre KbEff KbRelativeObject "
        "KbBoundary KbTime KbState KbDistance KbReason KbConflict KbRepaired KbDropped "
        "QUERY_SCHEMA DERIVED_HEADER derived_text"
    ),
    "query": "QueryError QueryTable QueryAnswers QUERY_DIRECTIVES refuse_directives run_query",
    "composition": (
        "COMPOSITION_PROGRAMS SceneObject SceneRole SceneDistance CollisionDistance Match "
        "Alternative WhyMemorisedGoal WhyNearest Reference WhyGoalIsReference "
        "WhyReferenceIsTarget Before Depth Position UnknownObject NoSkill Collision Circular "
        "NoReference MissingObject NothingPlaced CompositionAtoms COMPOSITION_HEADER "
        "composition_text solve_composition"
    ),
}
_HOMES: dict[str, str] = {
    name: module for module, names in _NAMES.items() for name in names.split()
}
"""The submodule that defines each re-exported name (or, for ``GroundedState``, ``VARIABLES``
and ``LogicError``, the first one that imports it)."""


def _submodule(sub: str) -> Any:
    """Submodule ``sub``, imported by the import statement's machinery (``-X importtime`` lists
    it; ``importlib.import_module`` would not)."""
    __import__(f"{__name__}.{sub}")
    return sys.modules[f"{__name__}.{sub}"]


def _star_imports() -> None:
    """Every submodule's public names into this package, as ``from .X import *`` put them."""
    namespace = globals()
    for sub in reversed(_SUBMODULES):  # the last star import's name won: it is set first here
        for key, value in vars(_submodule(sub)).items():
            if not key.startswith("_"):
                namespace.setdefault(key, value)  # a name looked up (or patched) already stays
    for sub in _SUBMODULES:  # a submodule, not a name of another, as after the star imports
        namespace[sub] = _submodule(sub)


if not TYPE_CHECKING:  # type checkers see the names of the star imports above, and only them

    def __getattr__(name: str) -> Any:
        if name in _SUBMODULES:
            return _submodule(name)
        home = _HOMES.get(name)
        if home is not None:
            value = getattr(_submodule(home), name)
        elif name.startswith("__"):
            raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
        else:
            _star_imports()
            if name not in globals():
                raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
            value = globals()[name]
        globals()[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(globals()) | set(_HOMES) | set(_SUBMODULES))
