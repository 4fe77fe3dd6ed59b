"""The table every demonstration of a task should learn: its actions' labels, preconditions and
effects (design §4–§5), one source for the tests and ``cobt bench tables``.

A table is a list of (label, pre, eff) per action, conditions as ``{"g": …, "o": …, "e": …}``
(the variables a condition does not constrain left out), the way a learned skill lists them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from ..errors import SimulationError

if TYPE_CHECKING:
    from ..skill import Skill

Table = list[tuple[str, dict[str, str], dict[str, str]]]

FIVE_ACTIONS: Table = [
    ("reach", {"e": "not_near"}, {"e": "near"}),
    ("grasp", {"e": "near"}, {"g": "close", "e": "near"}),
    ("transport", {"g": "close", "e": "near"}, {"o": "on_goal", "e": "near"}),
    ("release", {"g": "close", "o": "on_goal", "e": "near"}, {"g": "open", "o": "on_goal"}),
    ("retreat", {"g": "open", "o": "on_goal", "e": "near"}, {"o": "on_goal", "e": "not_near"}),
]
"""A pick-and-place (and every task whose target goes straight from its start to its goal)."""

SIX_ACTIONS: Table = [
    ("reach", {"e": "not_near"}, {"e": "near"}),
    ("grasp", {"e": "near"}, {"g": "close", "e": "near"}),
    ("transport", {"g": "close", "e": "near"}, {"g": "close", "o": "near", "e": "near"}),
    ("place", {"g": "close", "o": "near", "e": "near"}, {"o": "on_goal", "e": "near"}),
    ("release", {"g": "close", "o": "on_goal", "e": "near"}, {"g": "open", "o": "on_goal"}),
    ("retreat", {"g": "open", "o": "on_goal", "e": "near"}, {"o": "on_goal", "e": "not_near"}),
]
"""A place with the extra ``o=near`` boundary (insert, erasing, pouring): the target comes to
its goal's neighbourhood before a careful last phase takes it onto the goal."""

EXPECTED: dict[str, Table] = {
    "pick_place": FIVE_ACTIONS,
    "drawer": FIVE_ACTIONS,
    "kit_cube": FIVE_ACTIONS,
    "kit_cylinder": FIVE_ACTIONS,
    "kit_block": FIVE_ACTIONS,
    "insert": SIX_ACTIONS,
    "erasing": SIX_ACTIONS,
    "pouring": SIX_ACTIONS,
}
"""Each demonstrated task's table (the composites kitting and drawer_pick_place are composed
from these)."""


def expected_table(task: str) -> Table:
    """The table demonstrations of ``task`` should learn."""
    if task not in EXPECTED:
        raise SimulationError(f"no expected table for task {task!r}; tasks: {', '.join(EXPECTED)}")
    return EXPECTED[task]


def table_of(skill: Skill) -> Table:
    """A learned skill's table, in the layout of EXPECTED."""
    return [(a.label, dict(a.pre), dict(a.eff)) for a in skill.actions]


def conditions_of(table: Table) -> list[tuple[dict[str, str], dict[str, str]]]:
    """The (pre, eff) pairs of ``table``, without the labels."""
    return [(pre, eff) for _, pre, eff in table]
