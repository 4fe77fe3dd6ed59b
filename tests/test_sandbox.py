"""Queries are sandboxed: directives that reach outside the query are refused before clingo reads
the text, and a query runs in a worker process under time, memory, answer and size limits, so a
runaway one delays no other."""

from __future__ import annotations

import dataclasses
import os
import random
import signal
import threading
import time

import pytest
from clingo import ast

from cobt import asp
from cobt.asp import QueryError
from cobt.cli import main
from cobt.knowledge_base import KnowledgeBase
from cobt.query import query
from cobt.sandbox import QueryLimits, QuerySandbox, run_query_limited

RUNAWAY = {
    "a grid of four million atoms": "p(X,Y) :- X=1..2000, Y=1..2000.",
    "an infinite chain": "n(0). n(X+1) :- n(X).",
}


def _refused(text: str, message: str) -> None:
    """The query ``text`` is refused (before it runs) with an error matching ``message``."""
    with pytest.raises(QueryError, match=message):
        asp.run_query(text, [])


@pytest.fixture(scope="module")
def sandbox():
    """Two workers with short limits (1 s, 256 MB), started before the tests time anything."""
    with QuerySandbox(workers=2, limits=QueryLimits(time_s=1.0, memory_mb=256)) as sandbox:
        sandbox.start(2)
        yield sandbox


@pytest.fixture(scope="module")
def kb(synthetic_skill, tmp_path_factory) -> KnowledgeBase:
    kb = KnowledgeBase(tmp_path_factory.mktemp("kb"))
    kb.save(synthetic_skill)
    kb.save(dataclasses.replace(synthetic_skill, name="other"))
    return kb


def rows(answers, table: int = 0) -> list[tuple]:
    return list(answers.tables[table].rows)


# --- directives: refused before clingo reads the text ----------------------------------------


@pytest.mark.parametrize(
    "text, position",
    [
        ('#include "/etc/hostname".', "query:1:1"),
        ('#include"/etc/hostname".', "query:1:1"),
        ('p.\n  #include\n"/etc/hostname".', "query:2:3"),
        ('#include %* a comment *% "/etc/hostname".', "query:1:1"),
        ('#include % a comment\n "/etc/hostname".', "query:1:1"),
        ("p. #include <incmode>.", "query:1:4"),
        ('p("%").#include "/etc/hostname".', "query:1:8"),
        ('p("\\\\"). #include "/etc/hostname".', "query:1:10"),
        ('%* a %* nested *% comment *% #include "/etc/hostname".', "query:1:30"),
        ('% a line comment ends at the line\n#include "/etc/hostname".', "query:2:1"),
        ('#include "/dev/stdin".', "query:1:1"),
    ],
)
def test_an_include_is_refused_with_its_position(text, position) -> None:
    with pytest.raises(
        QueryError, match=f"uses #include at {position}: a query may not read files"
    ):
        asp.run_query(text, [])


def test_a_refused_include_says_nothing_of_the_file(tmp_path) -> None:
    secret = tmp_path / "secret.lp"
    secret.write_text('api_key("s3cr3t").\n')
    broken = tmp_path / "broken.lp"
    broken.write_text("api_key(\n")
    messages = set()
    for path in (secret, broken, tmp_path / "missing.lp"):
        with pytest.raises(QueryError) as refused:
            asp.run_query(f'#include "{path}". leak(X) :- api_key(X).', [])
        messages.add(str(refused.value))
    (message,) = messages  # the same words whether the file exists, parses or not
    assert "s3cr3t" not in message and "#show, #defined, #const, #program base" in message


@pytest.mark.parametrize(
    "text, directive, position",
    [
        ("#script (python)\nimport os\nos.system('true')\n#end.", "script", "query:1:1"),
        ("p.\n#script(lua) os.execute('true') #end.", "script", "query:2:1"),
        ("#python print(1) #end.", "python", "query:1:1"),
        ("#lua print(1) #end.", "lua", "query:1:1"),
    ],
)
def test_a_script_is_refused_with_its_position(text, directive, position) -> None:
    _refused(text, f"uses #{directive} at {position}: a query may not run")


@pytest.mark.parametrize(
    "text, directive",
    [
        ("a. #minimize { 1 : a }.", "minimize"),
        ("#external a.", "external"),
        ("#heuristic a. [1,true]", "heuristic"),
        ("#project a.", "project"),
        ("#theory t { }.", "theory"),
        ("#import x.", "import"),
    ],
)
def test_directives_that_direct_the_solver_are_refused(text, directive) -> None:
    _refused(text, f"uses #{directive} at query:1:")


@pytest.mark.parametrize(
    "text, message",
    [
        ("#program other. p.", r"Program statement at query:1:1 .*only #program base"),
        ("#program base(x). p.", r"Program statement .*only #program base"),
        ("a. :~ a. [1@0] #show a/0.", r"Minimize statement at query:1:4 .*not optimised"),
    ],
)
def test_statements_the_scanner_lets_through_are_checked_after_parsing(text, message) -> None:
    _refused(text, message)


def test_include_inside_a_string_or_a_comment_is_text() -> None:
    text = (
        'p("#include \\"/etc/hostname\\"."). % #include "/etc/hostname".\n'
        "%* #script (python) #end. *% #show p/1."
    )
    answers = asp.run_query(text, [])
    assert rows(answers) == [('#include "/etc/hostname".',)]


def test_the_allowed_directives_answer() -> None:
    text = (
        "#const n = 3. #program base. p(1..n). #defined q/1. big :- #count { X : p(X) } >= n. "
        "top(M) :- M = #max { X : p(X) }. low(#inf). #show big/0. #show top/1. #show low/1."
    )
    tables = {t.predicate: t.rows for t in asp.run_query(text, []).tables}
    assert tables == {"big/0": ((),), "top/1": ((3,),), "low/1": (("#inf",),)}


@pytest.mark.parametrize(
    "text, message",
    [
        ('p("a\\q #include "/etc/hostname". ").', r"escape '\\\\q' at query:1:5"),
        ('p("no end\n#include "/etc/hostname".', r"string at query:1:3 is not closed on its line"),
        ("p. %* no end #include", r"block comment at query:1:4 is not closed"),
        ('p.\0#include "/etc/hostname".', r"NUL character at query:1:3"),
    ],
)
def test_text_clingo_might_read_otherwise_is_refused(text, message) -> None:
    _refused(text, message)


def test_the_scanner_refuses_every_text_in_which_clingo_reads_a_file(tmp_path) -> None:
    """Seeded random texts of strings, comments, escapes and an #include: whenever clingo's
    parser opens the included file, the scanner has refused the text."""
    included = tmp_path / "included.lp"
    included.write_text("leaked(\n")  # a syntax error, so that clingo names the file
    pieces = [f'#include "{included}".', "%", "%*", "*%", '"', "\\", "\n", "\r", "p.", " ", '"a"',
              '\\"', "\\\\", "#show.", "x", "\0"]  # fmt: skip
    rng = random.Random(0)
    reads = accepted_strings = 0
    for _ in range(3000):
        text = "".join(rng.choice(pieces) for _ in range(rng.randint(1, 7)))
        messages: list[str] = []
        statements: list[ast.AST] = []
        try:
            ast.parse_string(
                text, statements.append, logger=lambda _c, m, out=messages: out.append(m)
            )
        except RuntimeError:
            pass  # a syntax error, in the text or in the included file
        read = any(str(included) in m for m in messages) or any(
            "leaked" in str(s) for s in statements
        )
        try:
            asp.refuse_directives(text)
        except QueryError:
            reads += read
            continue
        assert not read, f"clingo read the included file from {text!r}, the scanner let it pass"
        accepted_strings += "#include" in text
    assert reads > 100 and accepted_strings > 10  # both kinds of text were tried


# --- limits: a runaway query is stopped and delays no other -----------------------------------


@pytest.mark.parametrize("name", list(RUNAWAY))
def test_a_runaway_query_is_stopped_at_its_limit(sandbox, name) -> None:
    t0 = time.perf_counter()
    with pytest.raises(
        QueryError, match=r"exceeded its (time limit of 1 s|memory limit of 256 MB)"
    ):
        sandbox.run(RUNAWAY[name], [])
    assert time.perf_counter() - t0 < 3.0
    assert rows(sandbox.run("p(1). #show p/1.", [])) == [(1,)]  # its worker was replaced


def test_a_query_over_its_memory_limit_is_stopped_with_the_limit_named(sandbox) -> None:
    limits = QueryLimits(time_s=20.0, memory_mb=64)
    t0 = time.perf_counter()
    with pytest.raises(QueryError, match="exceeded its memory limit of 64 MB"):
        sandbox.run(RUNAWAY["a grid of four million atoms"], [], limits)
    assert time.perf_counter() - t0 < 10.0  # the memory limit, well before the time limit


def test_while_a_runaway_query_runs_another_is_answered(sandbox) -> None:
    limits = QueryLimits(time_s=2.0)
    failed: list[QueryError] = []

    def runaway() -> None:
        try:
            sandbox.run(RUNAWAY["an infinite chain"], [], limits)
        except QueryError as error:
            failed.append(error)

    thread = threading.Thread(target=runaway)
    thread.start()
    time.sleep(0.3)  # the runaway query is in its worker
    t0 = time.perf_counter()
    answers = sandbox.run("p(X) :- X = 1..3.", [])
    took = time.perf_counter() - t0
    assert thread.is_alive(), "the runaway query ended before the other was answered"
    thread.join()
    assert rows(answers) == [(1,), (2,), (3,)]
    assert took < 1.0
    assert "exceeded its" in str(failed[0])


def test_four_include_queries_at_once_are_refused_at_once(sandbox) -> None:
    errors: list[str] = []

    def ask() -> None:
        with pytest.raises(QueryError) as refused:
            sandbox.run('#include "/dev/stdin".', [])
        errors.append(str(refused.value))

    t0 = time.perf_counter()
    threads = [threading.Thread(target=ask) for _ in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert time.perf_counter() - t0 < 1.0
    assert len(errors) == 4 and all("#include at query:1:1" in e for e in errors)


def test_answers_over_the_row_limit_are_refused(sandbox) -> None:
    limits = QueryLimits(max_rows=100)
    assert len(rows(sandbox.run("p(X) :- X = 1..100.", [], limits))) == 100
    with pytest.raises(QueryError, match="has 101 answers, more than the limit of 100"):
        sandbox.run("p(X) :- X = 1..101.", [], limits)


def test_answers_over_the_size_limit_are_refused(sandbox) -> None:
    limits = QueryLimits(max_bytes=2_000)
    text = 'p(X, "{}") :- X = 1..{}.'
    assert len(rows(sandbox.run(text.format("a" * 40, 10), [], limits))) == 10
    with pytest.raises(QueryError, match=r"take \d+ bytes, more than the limit of 2000"):
        sandbox.run(text.format("a" * 40, 100), [], limits)


def test_a_query_error_in_the_worker_is_the_same_query_error(sandbox) -> None:
    with pytest.raises(QueryError, match=r"does not parse: query:1:11-12: error: syntax error"):
        sandbox.run("eff(S,A,g,", [])


@pytest.mark.parametrize("field", ["time_s", "memory_mb", "max_rows", "max_bytes"])
def test_a_limit_must_be_positive(field) -> None:
    with pytest.raises(QueryError, match=f"query limit {field}=0 must be positive and finite"):
        QueryLimits(**{field: 0})


# --- the knowledge-base query and the command line --------------------------------------------


def test_a_knowledge_base_query_runs_in_the_sandbox(kb, sandbox) -> None:
    answers = query(kb, "eff(S,A,g,close)", sandbox=sandbox)
    assert rows(answers) == [("cube_to_tray", 2), ("other", 2)]
    with pytest.raises(QueryError, match="exceeded its time limit of 0.5 s"):
        query(kb, RUNAWAY["an infinite chain"], sandbox=sandbox, limits=QueryLimits(time_s=0.5))


def test_in_process_a_query_still_has_its_directives_checked_and_answers_capped(kb) -> None:
    with pytest.raises(QueryError, match="#include"):
        query(kb, '#include "/etc/hostname".', isolated=False)
    with pytest.raises(QueryError, match="more than the limit of 1"):
        query(kb, "skill(S)", isolated=False, limits=QueryLimits(max_rows=1))


def test_the_shared_sandbox_answers_run_query_limited(kb) -> None:
    assert rows(run_query_limited("p(X) :- X = 1..2.", [])) == [(1,), (2,)]


def test_an_include_on_the_command_line_is_an_error_message(kb, capsys) -> None:
    assert main(["query", '#include "/etc/hostname".', "--kb", str(kb.root)]) == 2
    err = capsys.readouterr().err
    assert "#include at query:1:1" in err and "may not read files" in err


# --- the planner: a query RPC runs in the sandbox ---------------------------------------------


@pytest.fixture(scope="module")
def planner(kb):
    """A planner in this process (3 query workers, 1 s limit) and a client, over loopback."""
    from cobt.services import protocol as p
    from cobt.services.bench import free_endpoint, wait_ready
    from cobt.services.client import Client
    from cobt.services.config import Network, open_session
    from cobt.services.planner import Planner

    endpoint = free_endpoint()
    session = open_session(Network("peer", (endpoint,)), "planner")
    planner = Planner(session, kb, workers=3, query_limits=QueryLimits(time_s=1.0))
    planner.start()
    planner.sandbox.start(3)
    client = Client(connect=[endpoint], mode="peer")
    wait_ready(client)
    yield client, p
    client.close()
    planner.close()
    session.close()


def test_an_include_over_rpc_is_refused_and_leaks_nothing(planner, tmp_path) -> None:
    client, p = planner
    secret = tmp_path / "secret.lp"
    secret.write_text('api_key("s3cr3t").\n')
    with pytest.raises(p.RemoteError) as refused:
        client.planner("query", {"query": f'#include "{secret}". leak(X) :- api_key(X).'}, 10.0)
    assert "#include at query:1:1" in refused.value.message
    assert "s3cr3t" not in refused.value.message


def test_over_rpc_runaway_queries_delay_neither_a_query_nor_a_listing(planner) -> None:
    client, p = planner
    failed: list[str] = []

    def runaway() -> None:
        with pytest.raises(p.RemoteError) as stopped:
            client.planner("query", {"query": RUNAWAY["an infinite chain"]}, 10.0)
        failed.append(stopped.value.message)

    threads = [threading.Thread(target=runaway) for _ in range(2)]
    for t in threads:
        t.start()
    time.sleep(0.3)  # both runaway queries are in their workers
    t0 = time.perf_counter()
    listed = client.planner("skills/list", {}, 10.0)
    answered = client.planner("query", {"query": "eff(S,A,g,close)"}, 10.0)
    took = time.perf_counter() - t0
    assert all(t.is_alive() for t in threads), "a runaway query ended before the others"
    for t in threads:
        t.join()
    assert len(listed["skills"]) == 2
    assert answered["answers"][0]["rows"] == [["cube_to_tray", 2], ["other", 2]]
    assert took < 0.7
    assert len(failed) == 2 and all("exceeded its time limit of 1 s" in m for m in failed)


def test_a_stopped_worker_is_gone_and_a_dead_idle_one_is_replaced(sandbox) -> None:
    pid = sandbox._idle[-1].pid  # the worker the next query takes
    with pytest.raises(QueryError, match="exceeded its"):
        sandbox.run(RUNAWAY["an infinite chain"], [])
    with pytest.raises(ProcessLookupError):
        os.kill(pid, 0)  # killed and reaped: no process left behind
    idle = sandbox._idle[-1]
    os.kill(idle.pid, signal.SIGKILL)  # as the system's OOM killer would, while it is idle
    assert idle.conn.poll(5.0)  # it is dead: its socket is at its end
    assert rows(sandbox.run("p(1). #show p/1.", [])) == [(1,)]
