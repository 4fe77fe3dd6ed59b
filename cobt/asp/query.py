"""The query engine: a user's query (an atom pattern or an ASP program) parsed with clingo's AST
and grounded over the skill-scoped facts of every skill (:data:`cobt.asp.knowledge.QUERY_SCHEMA`).
"""

from __future__ import annotations

import re
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import clingo
from clingo import ast

from cobt.errors import LogicError

from .knowledge import QUERY_SCHEMA


class QueryError(LogicError):
    """A knowledge-base query is malformed or has no answer set: quotes clingo's message."""


@dataclass(frozen=True)
class QueryTable:
    """The answers of one shown predicate (``predicate`` "name/arity", or None for the
    variables of an atom pattern): ``columns`` names, ``rows`` sorted, each value an int or a
    str (constants and strings as their text, other terms as ASP text)."""

    predicate: str | None
    columns: tuple[str, ...]
    rows: tuple[tuple[int | str, ...], ...]


@dataclass(frozen=True)
class QueryAnswers:
    """All answers of a query: a table per shown predicate, and clingo's warnings (atoms the
    query uses that no skill fact or rule defines)."""

    tables: tuple[QueryTable, ...]
    warnings: tuple[str, ...]


# --- what a query may say: directives checked before clingo reads the text -------------------
#
# clingo's parser resolves `#include` while it parses (it opens the file), so the text of a
# query is scanned here first, the way clingo's lexer reads it: strings ("..." with the escapes
# \" \\ \n, on one line) and comments (% to the end of the line, %* ... *% nested) are skipped,
# and every other `#name` must be one of QUERY_DIRECTIVES. What the scanner cannot read exactly
# as clingo does (a malformed string, an open block comment, a NUL character) is refused too.

QUERY_DIRECTIVES = frozenset(
    {
        # statements: what to show, predicates defined elsewhere, constants, the base part
        "show", "defined", "const", "program",
        # aggregates and special terms inside rules
        "count", "sum", "min", "max", "inf", "infimum", "sup", "supremum", "true", "false",
    }
)  # fmt: skip
"""The ``#`` directives a query may use (``#program`` only as ``#program base.``); nothing
else, so a query can neither read files (``#include``), run code (``#script``, ``#lua``,
``#python``), nor change how the knowledge base is solved."""

_NO_FILES = "a query may not read files"
_NO_SCRIPTS = "a query may not run scripts"
_NO_OPTIMISATION = "a query is answered from its first answer set, not optimised"
_NO_SOLVER_DIRECTIVES = "a query may not direct the solver"
_REFUSED_DIRECTIVES = {
    "include": _NO_FILES,
    "script": _NO_SCRIPTS,
    "lua": _NO_SCRIPTS,
    "python": _NO_SCRIPTS,
    "end": _NO_SCRIPTS,
    "minimize": _NO_OPTIMISATION,
    "minimise": _NO_OPTIMISATION,
    "maximize": _NO_OPTIMISATION,
    "maximise": _NO_OPTIMISATION,
    "external": _NO_SOLVER_DIRECTIVES,
    "heuristic": _NO_SOLVER_DIRECTIVES,
    "project": _NO_SOLVER_DIRECTIVES,
    "edge": _NO_SOLVER_DIRECTIVES,
    "theory": _NO_SOLVER_DIRECTIVES,
}
"""Why a directive is refused; any other name is not a directive a query may use."""

_VALID_DIRECTIVES = (
    "the directives a query may use: #show, #defined, #const, #program base, and the "
    "aggregates and terms #count, #sum, #min, #max, #inf, #sup, #true, #false"
)
_DIRECTIVE_NAME = re.compile(r"[A-Za-z_][A-Za-z0-9_']*")
_STRING_ESCAPES = frozenset('"\\n')


def refuse_directives(query: str) -> None:
    """Refuse a query that uses a directive other than :data:`QUERY_DIRECTIVES` (outside its
    strings and comments), or that clingo's lexer might read otherwise than this scanner.

    Reads the text only; clingo never sees a refused query.

    Raises:
        QueryError: naming the directive (or the malformed string or comment) and its position
            ``query:LINE:COLUMN`` (1-based, columns in characters).
    """
    n = len(query)
    i = 0
    while i < n:
        c = query[i]
        if c == "\0":
            raise QueryError(
                f"the query has a NUL character at {_position(query, i)}; a query is text"
            )
        if c == '"':
            i = _string_end(query, i)
        elif query.startswith("%*", i):
            i = _block_comment_end(query, i)
        elif c == "%":
            end = query.find("\n", i)
            i = n if end < 0 else end + 1
        elif c == "#":
            match = _DIRECTIVE_NAME.match(query, i + 1)
            name = match.group() if match else ""
            if name and name not in QUERY_DIRECTIVES:
                why = _REFUSED_DIRECTIVES.get(name, "it is not a directive a query may use")
                raise QueryError(
                    f"the query uses #{name} at {_position(query, i)}: {why}; {_VALID_DIRECTIVES}"
                )
            i = match.end() if match else i + 1
        else:
            i += 1


def _string_end(text: str, start: int) -> int:
    """The index after the string that opens at ``start`` (clingo's strings: one line, the
    escapes \\" \\\\ \\n)."""
    i = start + 1
    while i < len(text):
        c = text[i]
        if c == '"':
            return i + 1
        if c == "\n":
            break
        if c == "\\":
            if i + 1 >= len(text) or text[i + 1] not in _STRING_ESCAPES:
                escape = text[i : i + 2].replace("\n", "\\n")
                raise QueryError(
                    f"the query's string at {_position(text, start)} has the escape {escape!r} "
                    f'at {_position(text, i)}; a string may only escape \\" \\\\ and \\n'
                )
            i += 2
        else:
            i += 1
    raise QueryError(
        f"the query's string at {_position(text, start)} is not closed on its line; close it "
        'with " (write \\" for a quote, \\n for a line break)'
    )


def _block_comment_end(text: str, start: int) -> int:
    """The index after the block comment that opens at ``start`` (``%* ... *%``, nested as
    clingo nests them)."""
    depth, i = 1, start + 2
    while i < len(text):
        if text.startswith("%*", i):
            depth, i = depth + 1, i + 2
        elif text.startswith("*%", i):
            depth, i = depth - 1, i + 2
            if depth == 0:
                return i
        else:
            i += 1
    raise QueryError(
        f"the query's block comment at {_position(text, start)} is not closed; close it with *%"
    )


def _position(text: str, i: int) -> str:
    """``query:LINE:COLUMN`` of index ``i`` of ``text``, both 1-based."""
    line = text.count("\n", 0, i) + 1
    column = i - (text.rfind("\n", 0, i) + 1) + 1
    return f"query:{line}:{column}"


_QUERY_STATEMENTS = frozenset(
    {
        ast.ASTType.Rule,
        ast.ASTType.ShowSignature,
        ast.ASTType.ShowTerm,
        ast.ASTType.Defined,
        ast.ASTType.Definition,
        ast.ASTType.Comment,
        ast.ASTType.Program,
    }
)


def _refuse_statements(statements: Sequence[ast.AST]) -> None:
    """The second line behind :func:`refuse_directives`: every parsed statement is a rule,
    ``#show``, ``#defined``, ``#const``, a comment or ``#program base.``."""
    for s in statements:
        kind = s.ast_type
        if kind == ast.ASTType.Program and (s.name != "base" or s.parameters):
            why = "only #program base. (the part that is grounded)"
        elif kind == ast.ASTType.Minimize:
            why = _NO_OPTIMISATION
        elif kind not in _QUERY_STATEMENTS:
            why = "a query may only have rules, #show, #defined, #const and #program base."
        else:
            continue
        begin = s.location.begin
        raise QueryError(
            f"the query has a {kind.name} statement at query:{begin.line}:{begin.column} "
            f"({str(s)[:80]!r}): {why}"
        )


def run_query(query: str, texts: Sequence[str], *, max_rows: int | None = None) -> QueryAnswers:
    """Answer ``query`` over facts given as ASP text (every skill's derived facts).

    ``query`` is either an atom pattern or a conjunction of literals (``eff(S,A,g,close),
    relative_object(S,A,tray)``): one table of the bindings of its variables; or an ASP program
    (it contains ``:-`` or a ``#`` directive): a table per shown predicate, its head predicates
    when it has no ``#show``. Its directives are checked (:func:`refuse_directives`) before
    clingo reads it. ``max_rows`` caps the answers (rows of all tables together).

    Runs in the calling process without time or memory limits: a query from a user runs in
    :mod:`cobt.sandbox`.

    Raises:
        QueryError: the query uses a directive a query may not use, does not parse, uses a
            predicate the knowledge base does not have (pattern), is unsafe, has no answer set,
            or has more than ``max_rows`` answers.
    """
    refuse_directives(query)
    messages: list[str] = []
    warnings: list[str] = []

    def log(code: clingo.MessageCode, message: str) -> None:
        if code == clingo.MessageCode.AtomUndefined:
            warnings.append(_query_location(message.strip()))
        else:
            messages.append(message.strip())

    is_program = ":-" in query or "#" in query
    statements: list[ast.AST] = []
    try:
        if is_program:
            ast.parse_string(query, statements.append, logger=log)
        else:
            ast.parse_string(":- " + query.strip().rstrip(".") + ".", statements.append, logger=log)
    except RuntimeError as error:
        detail = "; ".join(messages) or str(error)
        offset = 0 if is_program else len(":- ")
        raise QueryError(
            f"the query {query!r} does not parse: {_query_location(detail, offset)}"
        ) from error
    _refuse_statements(statements)
    statements = [
        s for s in statements if s.ast_type not in (ast.ASTType.Program, ast.ASTType.Comment)
    ]
    if is_program:
        program, columns = _program_query(statements)
    else:
        program, columns = _pattern_query(query, statements)
    # A queryable predicate no skill has facts of (repaired/1 in a KB without repairs) is no
    # reason for a warning.
    program += [ast.Defined(_LOCATION, p.meta.name, p.meta.arity, True) for p in QUERY_SCHEMA]

    control = clingo.Control(["--models=2"], logger=log)
    try:
        for text in texts:
            control.add("base", [], text)
        with ast.ProgramBuilder(control) as builder:
            for statement in program:
                builder.add(statement)
        control.ground([("base", [])])
    except RuntimeError as error:
        detail = "; ".join(messages) or str(error)
        raise QueryError(
            f"the query {query!r} cannot be grounded: {_query_location(detail)}"
        ) from error
    models: list[Sequence[clingo.Symbol]] = []

    def on_model(model: clingo.Model) -> bool:
        models.append(model.symbols(shown=True))
        return max_rows is None or len(models[-1]) <= max_rows

    control.solve(on_model=on_model)
    if not models:
        raise QueryError(
            f"the query {query!r} has no answer set: its constraints rule out every model"
        )
    if max_rows is not None and len(models[0]) > max_rows:
        raise QueryError(
            f"the query {query!r} has {len(models[0])} answers, more than the limit of "
            f"{max_rows}; narrow it (bind more arguments, add literals, #show fewer predicates)"
        )
    if len(models) > 1:
        warnings.append("the query has several answer sets (a choice rule?); these are the first's")
    return QueryAnswers(_tables(models[0], columns, is_program), tuple(dict.fromkeys(warnings)))


_LOCATION = ast.Location(ast.Position("<query>", 1, 1), ast.Position("<query>", 1, 1))


def _pattern_query(
    query: str, statements: list[ast.AST]
) -> tuple[list[ast.AST], dict[tuple[str, int], tuple[str, ...]]]:
    """``#show (V1,..,Vn) : <pattern>.`` and ``#show.``: the bindings of the pattern's variables."""
    if len(statements) != 1:
        raise QueryError(
            f"the query {query!r} is not one pattern; join literals with ',' or write a "
            "program with rules (':-')"
        )
    (constraint,) = statements
    known = {(p.meta.name, p.meta.arity) for p in QUERY_SCHEMA}
    for name, arity in _atoms(constraint.body):
        if (name, arity) not in known:
            schema = ", ".join(f"{p.meta.name}/{p.meta.arity}" for p in QUERY_SCHEMA)
            raise QueryError(
                f"the query {query!r} uses {name}/{arity}, which no skill fact has; the "
                f"queryable predicates, each with the skill as first argument: {schema}"
            )
    variables = tuple(
        dict.fromkeys(v for v in _variables(constraint.body) if not v.startswith("_"))
    )
    term = ast.Function(_LOCATION, "", [ast.Variable(_LOCATION, v) for v in variables], 0)
    show = ast.ShowTerm(_LOCATION, term, constraint.body)
    hide = ast.ShowSignature(_LOCATION, "", 0, True)
    return [hide, show], {("", len(variables)): variables}


def _program_query(
    statements: list[ast.AST],
) -> tuple[list[ast.AST], dict[tuple[str, int], tuple[str, ...]]]:
    """The program as given, showing its head predicates when it shows nothing itself (and
    only its show terms when it has no ``#show p/n``); a column is named by the variable the
    rule heads of its predicate agree on at that position."""
    heads: dict[tuple[str, int], list[tuple[str, ...]]] = {}
    signatures = terms = False
    for s in statements:
        signatures |= s.ast_type == ast.ASTType.ShowSignature
        terms |= s.ast_type == ast.ASTType.ShowTerm
        if s.ast_type == ast.ASTType.Rule and s.head.ast_type == ast.ASTType.Literal:
            atom = s.head.atom
            if (
                atom.ast_type == ast.ASTType.SymbolicAtom
                and atom.symbol.ast_type == ast.ASTType.Function
            ):
                f = atom.symbol
                arg_names = tuple(
                    a.name if a.ast_type == ast.ASTType.Variable else "" for a in f.arguments
                )
                heads.setdefault((f.name, len(f.arguments)), []).append(arg_names)
    names = {
        signature: tuple(_column(variants, i) for i in range(signature[1]))
        for signature, variants in heads.items()
    }
    program = list(statements)
    if signatures:
        shown = [
            (s.name, s.arity)
            for s in statements
            if s.ast_type == ast.ASTType.ShowSignature and s.name and s.positive
        ]
    else:
        # Without `#show p/n` clingo shows every atom, the whole knowledge base included.
        program.append(ast.ShowSignature(_LOCATION, "", 0, True))
        shown = [] if terms else list(heads)
        program += [ast.ShowSignature(_LOCATION, n, a, True) for n, a in shown]
    columns = {
        signature: names.get(signature, tuple(f"arg{i}" for i in range(1, signature[1] + 1)))
        for signature in shown
    }
    return program, columns


def _column(heads: list[tuple[str, ...]], i: int) -> str:
    """The variable all ``heads`` have at position ``i`` ('' = not a variable), else argI."""
    names = {head[i] for head in heads}
    name = names.pop() if len(names) == 1 else ""
    return name if name and not name.startswith("_") else f"arg{i + 1}"


def _children(node: ast.AST) -> Iterable[ast.AST]:
    for key in node.child_keys:
        child = getattr(node, key)
        if isinstance(child, ast.AST):
            yield child
        elif isinstance(child, Sequence) and not isinstance(child, str):
            yield from (c for c in child if isinstance(c, ast.AST))


def _walk(nodes: Iterable[ast.AST]) -> Iterable[ast.AST]:
    for node in nodes:
        yield node
        yield from _walk(_children(node))


def _variables(body: Iterable[ast.AST]) -> Iterable[str]:
    return (n.name for n in _walk(body) if n.ast_type == ast.ASTType.Variable)


def _atoms(body: Iterable[ast.AST]) -> Iterable[tuple[str, int]]:
    for n in _walk(body):
        if n.ast_type == ast.ASTType.SymbolicAtom and n.symbol.ast_type == ast.ASTType.Function:
            yield n.symbol.name, len(n.symbol.arguments)


def _query_location(message: str, offset: int = 0) -> str:
    """clingo's message about the query, its columns counted in the user's text."""

    def shift(m: re.Match) -> str:
        cols = "-".join(str(max(1, int(c) - offset)) for c in m[2].split("-"))
        return f"{m[1]}{cols}:"

    message = re.sub(r"(<string>:1:)([\d-]+):", shift, message)
    return message.replace("<string>:", "query:")


def _tables(
    symbols: Sequence[clingo.Symbol],
    columns: dict[tuple[str, int], tuple[str, ...]],
    is_program: bool,
) -> tuple[QueryTable, ...]:
    """A table per signature of ``columns`` (named by its values; empty when nothing matched)
    and per further shown signature, rows sorted."""
    groups: dict[tuple[str, int], set[tuple[int | str, ...]]] = {s: set() for s in columns}
    for symbol in symbols:
        if symbol.type != clingo.SymbolType.Function:
            groups.setdefault(("", 1), set()).add((_python(symbol),))
            continue
        groups.setdefault((symbol.name, len(symbol.arguments)), set()).add(
            tuple(_python(a) for a in symbol.arguments)
        )
    tables = []
    for (name, arity), rows in groups.items():
        names = columns.get((name, arity)) or tuple(f"arg{i}" for i in range(1, arity + 1))
        predicate = (f"{name}/{arity}" if name else "term") if is_program else None
        ordered = tuple(sorted(rows, key=lambda row: tuple((isinstance(v, str), v) for v in row)))
        tables.append(QueryTable(predicate, names, ordered))
    return tuple(tables)


def _python(symbol: clingo.Symbol) -> int | str:
    if symbol.type == clingo.SymbolType.Number:
        return symbol.number
    if symbol.type == clingo.SymbolType.String:
        return symbol.string
    if symbol.type == clingo.SymbolType.Function and not symbol.arguments and symbol.name:
        return symbol.name
    return str(symbol)
