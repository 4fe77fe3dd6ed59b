"""Programs and solving: the ASP programs of ``cobt/logic`` (package data) read and parsed once,
grounded with typed facts, solved, and the shown atoms returned.

Every call into clingo goes through :func:`solve` or :func:`solve_optimal`; the other modules of
this package only declare predicates and read typed atoms back.
"""

from __future__ import annotations

import dataclasses
import functools
import importlib.resources
import math
import re
import typing
from collections.abc import Callable, Hashable, Iterable, Sequence

import clingo
from clingo import ast
from clorm import (
    BaseField,
    Predicate,
    unify,
)

from cobt.errors import LogicError

LOGIC = importlib.resources.files("cobt") / "logic"
"""The ASP programs: package data of ``cobt`` (``cobt/logic/*.lp``; the repository's top-level
``logic/`` is a link to that folder)."""

UNKNOWN = "unknown"
"""The constant the programs use for an unknown value."""


_IDENTIFIER = re.compile(r"^_*[a-z][A-Za-z0-9_']*$")


class NameField(BaseField):
    """A skill or object name: an ASP constant when it is a lowercase identifier (``cube``),
    else a string (``"Cube-2"``), so that queries can write names as they are."""

    pytocl = lambda name: (  # noqa: E731 (clorm reads the conversions as class attributes)
        clingo.Function(name) if _IDENTIFIER.match(name) and name != "not" else clingo.String(name)
    )
    cltopy = lambda symbol: (  # noqa: E731
        symbol.name if symbol.type == clingo.SymbolType.Function else symbol.string
    )


R = typing.TypeVar("R", bound=Hashable)  # a frozen dataclass of typed atoms


@functools.cache
def record_kinds(record: type) -> dict[str, type[Predicate]]:
    """The predicate of each field of ``record``, a dataclass whose every field is annotated
    ``tuple[P, ...]`` with one predicate P (the atoms of P that a solve shows)."""
    hints = typing.get_type_hints(record)
    return {f.name: typing.get_args(hints[f.name])[0] for f in dataclasses.fields(record)}


def typed_record(record: type[R], symbols: Iterable[clingo.Symbol]) -> R:
    """``record`` (see :func:`record_kinds`) holding the atoms among ``symbols`` of each field's
    predicate, as typed predicates, each tuple sorted."""
    kinds = record_kinds(record)
    by_kind: dict[type, list[Predicate]] = {kind: [] for kind in kinds.values()}
    for fact in unify(list(by_kind), symbols):
        by_kind[type(fact)].append(fact)
    return record(**{name: tuple(sorted(by_kind[kind])) for name, kind in kinds.items()})


def fact_lines(
    facts: Iterable[Predicate], starts_line: Callable[[Predicate], bool], header: str | None = None
) -> str:
    """Facts as ASP text: the ``header`` line (if any), then the facts, a new line before each fact
    that ``starts_line`` accepts."""
    lines: list[list[str]] = [[header] if header is not None else [], []]
    for fact in facts:
        if starts_line(fact):
            lines.append([])
        lines[-1].append(f"{fact.raw}.")
    return "\n".join(" ".join(line) for line in lines if line) + "\n"


def milliseconds(seconds: float) -> int:
    """Seconds as the integer milliseconds the programs compare."""
    if not math.isfinite(seconds):
        raise LogicError(f"boundary time {seconds!r} s is not finite")
    return round(seconds * 1000)


# --- programs and solving --------------------------------------------------------------------


@functools.cache
def program(name: str) -> str:
    """The text of ``logic/<name>``, read once.

    Raises:
        LogicError: the ``logic/`` directory or the program is missing.
    """
    path = LOGIC / name
    if not path.is_file():
        available = (
            ", ".join(sorted(p.name for p in LOGIC.iterdir() if p.name.endswith(".lp")))
            if LOGIC.is_dir()
            else "none: the package's logic/ folder is missing"
        )
        raise LogicError(f"ASP program {name} is not in the cobt package (available: {available})")
    return path.read_text(encoding="utf-8")


@functools.cache
def _parsed(name: str) -> tuple[ast.AST, ...]:
    """The statements of ``logic/<name>``, parsed once (parsing costs more than grounding)."""
    statements: list[ast.AST] = []
    try:
        ast.parse_string(program(name), statements.append)
    except RuntimeError as error:
        raise LogicError(f"ASP program logic/{name} does not parse: {error}") from error
    return tuple(statements)


def _grounded(
    programs: Sequence[str],
    facts: Iterable[Predicate | clingo.Symbol],
    texts: Sequence[str],
    arguments: Sequence[str] = (),
) -> clingo.Control:
    messages: list[str] = []

    def log(_code: clingo.MessageCode, message: str) -> None:
        messages.append(message.strip())

    control = clingo.Control(["--warn=none", *arguments], logger=log)
    try:
        with ast.ProgramBuilder(control) as builder:
            for name in programs:
                for statement in _parsed(name):
                    builder.add(statement)
        for text in texts:
            control.add("base", [], text)
        with control.backend() as backend:
            for fact in facts:
                symbol = fact.raw if isinstance(fact, Predicate) else fact
                backend.add_rule([backend.add_atom(symbol)])
        control.ground([("base", [])])
    except RuntimeError as error:
        detail = "; ".join(messages) or str(error)
        raise LogicError(f"clingo could not ground {', '.join(programs)}: {detail}") from error
    return control


def solve(
    programs: Sequence[str],
    facts: Iterable[Predicate | clingo.Symbol] = (),
    *,
    texts: Sequence[str] = (),
) -> tuple[clingo.Symbol, ...]:
    """Ground and solve once; return the shown atoms of the last model found.

    Args:
        programs: names of programs under ``logic/``, loaded in this order.
        facts: typed facts (clorm predicates or clingo symbols) added before grounding.
        texts: further ASP text taken as it is (a stored fact file, a user's query).

    For a stratified program the last model is the only one; for an optimisation it is an
    optimal one.

    Raises:
        LogicError: a program is missing or malformed, or there is no model.
    """
    control = _grounded(programs, facts, texts)
    last: Sequence[clingo.Symbol] | None = None

    def on_model(model: clingo.Model) -> None:
        nonlocal last
        last = model.symbols(shown=True)

    result = control.solve(on_model=on_model)
    if not result.satisfiable or last is None:
        raise LogicError(f"the programs {', '.join(programs)} have no model for these facts")
    return tuple(last)


def solve_optimal(
    programs: Sequence[str],
    facts: Iterable[Predicate | clingo.Symbol] = (),
    *,
    texts: Sequence[str] = (),
) -> tuple[tuple[clingo.Symbol, ...], ...]:
    """Every optimal model (its shown atoms) of an optimisation; empty when there is no model.

    Raises:
        LogicError: a program is missing or malformed.
    """
    control = _grounded(programs, facts, texts, ("--opt-mode=optN", "--models=0"))
    optimal: list[tuple[clingo.Symbol, ...]] = []

    def on_model(model: clingo.Model) -> None:
        if model.optimality_proven:
            optimal.append(tuple(model.symbols(shown=True)))

    control.solve(on_model=on_model)
    return tuple(optimal)
